"""Command line of the training stages (pipeline/train_ppo.py, pipeline/train_dqn.py)."""

from __future__ import annotations

import argparse
import importlib


def main(algo: str, argv=None) -> None:
    ap = argparse.ArgumentParser(
        description=f"Stage train_{algo}: {algo.upper()} on SatAvoidVecEnv -> models/{algo}/ "
        f"(docs/contracts.md). Resumes from the last checkpoint in "
        f"<training.cache_dir>/{algo}/ when it matches the params hash.")
    ap.add_argument("--params", default=None, help="params.yaml (default: ./params.yaml)")
    ap.add_argument("--out", default=f"models/{algo}", help="output directory")
    ap.add_argument("--work-dir", default=None,
                    help=f"checkpoint directory (default: <training.cache_dir>/{algo})")
    ap.add_argument("--fresh", action="store_true", help="ignore any checkpoint")
    args = ap.parse_args(argv)
    from satavoid.config import load_params

    train = importlib.import_module(f"satavoid.training.{algo}").train
    train(load_params(args.params), out_dir=args.out, work_dir=args.work_dir,
          resume=not args.fresh)
