"""Stage train_dqn: DQN on SatAvoidVecEnv -> models/dqn/ (docs/contracts.md).

Resumes from the last checkpoint in <training.cache_dir>/dqn/ when it matches the params hash.
"""

import argparse

from satavoid.config import load_params
from satavoid.training.dqn import train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None, help="params.yaml (default: ./params.yaml)")
    ap.add_argument("--out", default="models/dqn", help="output directory")
    ap.add_argument("--work-dir", default=None,
                    help="checkpoint directory (default: <training.cache_dir>/dqn)")
    ap.add_argument("--fresh", action="store_true", help="ignore any checkpoint")
    args = ap.parse_args()
    train(load_params(args.params), out_dir=args.out, work_dir=args.work_dir,
          resume=not args.fresh)


if __name__ == "__main__":
    main()
