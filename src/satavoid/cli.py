"""The `satavoid` command line: one subcommand per pipeline stage.

    satavoid fetch-tle | build-blueprints | train-ppo | train-dqn | evaluate | report
             | apply-profile  [--params PATH] [options]

`pipeline/<stage>.py`, what dvc.yaml runs, are shims over `main` (`python
pipeline/train_ppo.py --fresh` is `satavoid train-ppo --fresh`). Every subcommand takes
`--params PATH`; without it the params come from `satavoid.config.load_params()`:
./params.yaml, else the source checkout's params.yaml, else the defaults packaged with
satavoid. Relative paths in a params file are taken from that file's folder.

Adding a subcommand (replay-cdm, sweep, ...) takes a few lines: an options function, a run
function returning the exit status, and a `register` call, here or in the module that
implements it:

    from satavoid.cli import Subcommand, register

    def _options(ap):
        ap.add_argument("--cdm-dir", required=True, help="folder of CDM files")

    register(Subcommand("replay-cdm", "replay CDM series against a controller", _options,
                        "satavoid.risk.replay:cli_run"))  # or the function itself

A run given as "module:function" is imported only when its subcommand runs, which keeps
`satavoid --help` fast; it receives the parsed `argparse.Namespace` (with `params`). A
module that registers its own subcommands is listed in EXTENSIONS with the names it
registers. `satavoid <name> ...` builds the parser of that one subcommand and imports only
the extension that registers it (if any): a pipeline stage loads its own code and nothing
else, which is what dvc.yaml's deps list (.ci/check_deps.py holds them against what each
stage loads). `satavoid --help`, or a name not known, imports every extension.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from satavoid import __version__

PROG = "satavoid"
# modules that call `register` at import -> the subcommands each registers (a test holds
# this against what importing them registers)
EXTENSIONS: dict[str, tuple[str, ...]] = {"satavoid.evaluation.robustness":
                                          ("evaluate-robustness",),
                                          "satavoid.sweep.cli": ("sweep",),
                                          "satavoid.repro": ("repro",)}
EXTENSION_MODULES: tuple[str, ...] = tuple(EXTENSIONS)
PARAMS_HELP = ("params file (default: ./params.yaml, else the source checkout's params.yaml, "
               "else the defaults packaged with satavoid)")


@dataclass(frozen=True)
class Subcommand:
    """One `satavoid <name>` subcommand.

    configure(parser) adds its options (None: none but --params); run(args) does the work
    and returns the exit status (None counts as 0), or is a "module:function" imported when
    the subcommand runs. --params is added to every subcommand, with `params_default` and
    `params_help`."""

    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None] | None
    run: Callable[[argparse.Namespace], int | None] | str
    description: str | None = None
    params_default: str | None = None
    params_help: str = PARAMS_HELP


SUBCOMMANDS: dict[str, Subcommand] = {}


def register(sub: Subcommand) -> Subcommand:
    """Add `sub` to the `satavoid` command line; a name already taken is an error."""
    if sub.name in SUBCOMMANDS:
        raise ValueError(f"satavoid subcommand {sub.name!r} is already registered")
    if isinstance(sub.run, str) and ":" not in sub.run:
        raise ValueError(f"subcommand {sub.name!r}: run {sub.run!r} must be a callable or "
                         "'module:function'")
    SUBCOMMANDS[sub.name] = sub
    return sub


def _runner(sub: Subcommand) -> Callable[[argparse.Namespace], int | None]:
    if callable(sub.run):
        return sub.run
    module, _, attr = sub.run.partition(":")
    return getattr(importlib.import_module(module), attr)


def build_parser(prog: str = PROG, only: str | None = None) -> argparse.ArgumentParser:
    """The command line; with `only` a registered subcommand's name (or one an extension
    registers), that subcommand alone, importing no other extension and configuring no
    other subcommand (some options functions import their module)."""
    if only is not None and only not in SUBCOMMANDS:
        owner = [m for m, names in EXTENSIONS.items() if only in names]
        for module in owner:
            importlib.import_module(module)
        if only not in SUBCOMMANDS:
            only = None
    if only is None:
        for module in EXTENSION_MODULES:
            importlib.import_module(module)
    ap = argparse.ArgumentParser(
        prog=prog,
        description="Reproducible pipeline for autonomous satellite collision avoidance in "
        "GEO: each subcommand is one stage of the DVC DAG (pipeline/<stage>.py).",
        epilog=f"`{prog} <subcommand> --help` lists its options. Without --params: "
        "./params.yaml, else the source checkout's params.yaml, else the packaged defaults.")
    ap.add_argument("--version", action="version", version=f"{prog} {__version__}")
    subs = ap.add_subparsers(dest="command", metavar="<subcommand>")
    for sub in SUBCOMMANDS.values() if only is None else (SUBCOMMANDS[only],):
        sp = subs.add_parser(sub.name, help=sub.help, description=sub.description or sub.help)
        sp.add_argument("--params", default=sub.params_default, metavar="PATH",
                        help=sub.params_help)
        if sub.configure is not None:
            sub.configure(sp)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run `satavoid <argv>`; returns the exit status (2: usage or params error)."""
    from satavoid.config import ConfigError

    argv = sys.argv[1:] if argv is None else list(argv)
    # the subcommand is the first word (the top level has only --help and --version)
    first = argv[0] if argv and not argv[0].startswith("-") else None
    ap = build_parser(only=first)
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_usage(sys.stderr)
        print(f"{PROG}: error: a subcommand is required (see `{PROG} --help`)",
              file=sys.stderr)
        return 2
    sub = SUBCOMMANDS[args.command]
    try:
        status = _runner(sub)(args)
    except ConfigError as err:  # the params' problem, already naming file and key
        print(f"{PROG} {sub.name}: error: {err}", file=sys.stderr)
        return 2
    return 0 if status is None else int(status)


# --------------------------------------------------------------------------- stages
def _fetch_tle_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default: tle.out_dir)")


def _fetch_tle(args: argparse.Namespace) -> int:
    from satavoid.astro.celestrak import fetch_tle_groups
    from satavoid.config import load_params

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    out = params.path(args.out if args.out is not None else params.tle.out_dir)
    manifest = fetch_tle_groups(params.tle, out, root=params.root)
    print(f"fetch_tle: wrote {out}")
    print(f"  {'group':<22} {'source':<10} {'records':>8} {'rejected':>8}  retrieved_utc")
    for group, entry in manifest["groups"].items():
        print(f"  {group:<22} {entry['source']:<10} {entry['records']:>8} "
              f"{len(entry['rejected']):>8}  {entry['retrieved_utc']}")
    return 0


def _build_blueprints_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", default=None, help="output folder (default: scenario.out_dir)")


def _build_blueprints(args: argparse.Namespace) -> int:
    from satavoid.config import load_params
    from satavoid.scenario.store import build_all

    params = load_params(args.params)
    man = build_all(params, params.path(args.out or params.scenario.out_dir))
    for split, s in man["splits"].items():
        print(f"{split}: {s['episodes']} episodes ({s['collision_course']} on a collision "
              f"course), sha256 {s['sha256'][:12]}")
    return 0


def _train_options(algo: str) -> Callable[[argparse.ArgumentParser], None]:
    def options(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--out", default=None,
                        help=f"output directory (default: models/{algo} in the params' folder)")
        ap.add_argument("--work-dir", default=None,
                        help=f"checkpoint directory (default: <training.cache_dir>/{algo})")
        ap.add_argument("--fresh", action="store_true", help="ignore any checkpoint")

    return options


def _train(algo: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        from satavoid.config import load_params

        train = importlib.import_module(f"satavoid.training.{algo}").train
        train(load_params(args.params), out_dir=args.out, work_dir=args.work_dir,
              resume=not args.fresh)
        return 0

    return run


def _evaluate_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--no-mlflow", action="store_true", help="do not log the run to MLflow")


def _evaluate(args: argparse.Namespace) -> int:
    from satavoid.config import load_params
    from satavoid.evaluation.evaluate import run

    run(load_params(args.params), log_mlflow=not args.no_mlflow)
    return 0


def _report_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--no-mlflow", action="store_true",
                    help="do not attach the report to the evaluate stage's MLflow run")


def _report(args: argparse.Namespace) -> int:
    from satavoid.config import load_params
    from satavoid.reporting.report import run

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = run(load_params(args.params),
                 mlflow_run_file=None if args.no_mlflow else "reports/mlflow_eval_run.json")
    print(f"report: {result.readme} ({len(result.tables)} tables, {len(result.figures)} "
          f"figures, {len(result.notes)} notes, mlflow={'yes' if result.mlflow_logged else 'no'})")
    return 0


def merge(base: dict, over: dict) -> dict:
    """`over` deep-merged into a copy of `base` (mappings merge, anything else replaces)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _set_key(data: dict, item: str) -> None:
    import yaml

    from satavoid.config import ConfigError

    key, eq, val = item.partition("=")
    if not eq or not key:
        raise ConfigError(f"--set {item!r}: expected KEY=YAML, e.g. tle.snapshot_dir=/abs/path")
    node: Any = data
    *parents, last = key.split(".")
    for i, p in enumerate(parents):
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {item!r}: {'.'.join(parents[:i + 1])} is not a mapping")
    try:
        node[last] = yaml.safe_load(val)
    except yaml.YAMLError as err:
        raise ConfigError(f"--set {item!r}: the value is not valid YAML ({err})") from None


def _apply_profile_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("profile", help="profile to merge in (e.g. params-smoke.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=YAML",
                    help="extra dotted override, e.g. tle.snapshot_dir=/abs/path (repeatable)")


def _apply_profile(args: argparse.Namespace) -> int:
    import yaml

    from satavoid.config import PACKAGED_PARAMS, parse_params, read_yaml

    target = Path(args.params)
    source = target if target.exists() else PACKAGED_PARAMS
    base = read_yaml(source)  # duplicate keys and syntax errors: ConfigError, with the line
    merged = merge(base or {}, read_yaml(args.profile) or {})
    for item in args.set:
        _set_key(merged, item)
    parse_params(merged, f"{target} + {args.profile}",  # fails loudly, naming the key
                 root=target.resolve().parent)
    base_name = target.name if source == target else "the packaged defaults"
    text = f"# generated by `satavoid apply-profile` from {base_name} + {args.profile}\n"
    target.write_text(text + yaml.safe_dump(merged, sort_keys=False))
    if source == target:
        print(f"applied {args.profile} to {target}")
    else:
        print(f"wrote {target}: {args.profile} applied to the packaged defaults ({source})")
    return 0


for _sub in (
    Subcommand("fetch-tle", "CelesTrak TLE groups -> tle.out_dir (DVC stage fetch_tle)",
               _fetch_tle_options, _fetch_tle,
               description="DVC stage fetch_tle: CelesTrak TLE groups -> data/raw/tle (see "
               "satavoid.astro.celestrak). Relative paths in params resolve against the "
               "params file's folder, from any working directory."),
    Subcommand("build-blueprints", "seeded train / validation / eval splits -> "
               "scenario.out_dir (DVC stage build_blueprints)",
               _build_blueprints_options, _build_blueprints),
    *(Subcommand(f"train-{algo}", f"{algo.upper()} on SatAvoidVecEnv -> models/{algo}/ "
                 f"(DVC stage train_{algo})", _train_options(algo), _train(algo),
                 description=f"Stage train_{algo}: {algo.upper()} on SatAvoidVecEnv -> "
                 f"models/{algo}/ (docs/contracts.md). Resumes from the last checkpoint in "
                 f"<training.cache_dir>/{algo}/ when it matches the params hash.")
      for algo in ("ppo", "dqn")),
    Subcommand("evaluate", "every controller on the eval split -> metrics.json, episodes, "
               "telemetry (DVC stage evaluate)", _evaluate_options, _evaluate),
    Subcommand("report", "tables, figures, dvc plots and reports/README.md from the eval "
               "outputs (DVC stage report)", _report_options, _report),
    Subcommand("apply-profile", "deep-merge a profile (e.g. params-smoke.yaml) into a params "
               "file, validating the result", _apply_profile_options, _apply_profile,
               description="Deep-merge a profile into the params file (--params, default "
               "./params.yaml), validating the result. A missing params file starts from the "
               "defaults packaged with satavoid (equal to the repo's params.yaml).",
               params_default="params.yaml",
               params_help="params file to update (default: ./params.yaml; created from the "
               "packaged defaults when missing)"),
):
    register(_sub)


def _replay_cdm_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("file", help="the CDM, KVN or XML (CCSDS 508.0-B-1)")
    ap.add_argument("--controllers", default=None, metavar="A,B",
                    help="comma-separated controllers (default: all; ppo / dqn only when "
                    "their model exists and matches the params)")
    ap.add_argument("--lead-steps", type=int, default=None, metavar="N",
                    help="control steps from the episode start to the TCA (default: the "
                    "middle of scenario.collision.ttc_steps)")
    ap.add_argument("--hbr", type=float, default=None, metavar="M",
                    help="hard-body radius, m (default: risk.hbr_m, else sat + debris radius "
                    "+ margin)")
    ap.add_argument("--models-dir", default=None, metavar="D",
                    help="folder of <algo>/model.zip (default: evaluation.models_dir)")
    ap.add_argument("--csv", default=None, metavar="OUT", help="also write the rows as CSV")


register(Subcommand("replay-cdm", "replay an operator's CDM (KVN or XML) against every "
                    "controller: Pc before / after, delta-v, miss", _replay_cdm_options,
                    "satavoid.evaluation.replay_cdm:cli_run"))


def _operational_eval_options(ap: argparse.ArgumentParser) -> None:
    from satavoid.operational.evaluate import cli_options

    cli_options(ap)


register(Subcommand("operational-eval", "the operational GEO conjunction profile: classical "
                    "and learned controllers on operational.events events -> --out "
                    "(metrics.json, headline.json, table.*, figures/, cdm/)",
                    _operational_eval_options, "satavoid.operational.evaluate:cli_run"))


def _operational_train_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("algo", choices=("ppo", "dqn"))
    ap.add_argument("--out", default=None, help="output folder (default: "
                    "models/operational/<algo>)")
    ap.add_argument("--seed", type=int, default=None, help="model seed (default: "
                    "operational.learned.<algo>.seed)")


def _operational_train(args: argparse.Namespace) -> int:
    import json

    from satavoid.config import resolve_params
    from satavoid.operational.train import train

    params = resolve_params(args.params)
    out = args.out or params.path(f"models/operational/{args.algo}")
    print(json.dumps(train(params, args.algo, out, seed=args.seed)))
    return 0


register(Subcommand("operational-train", "train a learned controller (PPO or DQN) on the "
                    "operational profile's decision env -> models/operational/<algo>",
                    _operational_train_options, _operational_train))


def _operational_seeds_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--seeds", default=None, metavar="S1,S2", help="model seeds (default: "
                    "operational.learned.seeds)")
    ap.add_argument("--algos", default="ppo,dqn", metavar="A,B")
    ap.add_argument("--events", type=int, default=None, help="evaluation events (default: "
                    "operational.events)")
    ap.add_argument("--work", default=None, help="models and per-seed metrics (default: "
                    ".cache/operational-seeds)")
    ap.add_argument("--out", default=None, help="summary folder (default: "
                    "reports/operational-seeds)")
    ap.add_argument("--jobs", type=int, default=1, help="trainings run at once")
    ap.add_argument("--overwrite", action="store_true", help="replace a study of other "
                    "params in --out (by default that is an error)")
    ap.add_argument("--summary-only", action="store_true", help="recompute the statistics, "
                    "checks and table of the study in --out from the per-seed rows its "
                    "summary.json holds (no training, no evaluation)")


register(Subcommand("operational-seeds", "the learned operational controllers over several "
                    "training seeds against the rule: mean, worst seed, IQM with bootstrap "
                    "intervals -> reports/operational-seeds", _operational_seeds_options,
                    "satavoid.operational.seeds:cli_run"))
