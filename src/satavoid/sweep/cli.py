"""`satavoid sweep`: registered at import (listed in satavoid.cli.EXTENSIONS); light
imports only, the work is in satavoid.sweep.runner."""

from __future__ import annotations

import argparse

from satavoid.cli import Subcommand, register


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("sweep_file", help="the sweep file (e.g. sweeps/smoke.yaml, docs/sweeps.md)")
    ap.add_argument(
        "--address",
        default=None,
        metavar="RAY_ADDRESS",
        help="join this Ray cluster (e.g. 10.0.0.1:6379; 'auto': the local one); "
        "default: start a local Ray for the sweep",
    )
    ap.add_argument(
        "--tracking-uri",
        default=None,
        metavar="URI",
        help="MLflow tracking store (e.g. http://host:5000 from `python -m "
        "satavoid.sweep.server start`); default: the base params' "
        "tracking.tracking_uri, else $MLFLOW_TRACKING_URI, else the project's "
        "sqlite store",
    )
    ap.add_argument("--no-mlflow", action="store_true", help="record results on disk only")
    ap.add_argument(
        "--num-cpus",
        type=int,
        default=None,
        metavar="N",
        help="CPUs of the local Ray (default: all; ignored with --address)",
    )
    ap.add_argument(
        "--out-dir",
        default=None,
        metavar="D",
        help="trial folders and records (default: the sweep file's out_dir)",
    )
    ap.add_argument(
        "--report-dir",
        default=None,
        metavar="D",
        help="summary tables and figure (default: reports/sweeps/<name>)",
    )
    ap.add_argument(
        "--summary-only",
        action="store_true",
        help="only (re)compute the summary from the recorded trial results",
    )
    ap.add_argument(
        "--list",
        action="store_true",
        help="list the trials (id, setting, seed, recorded status) and exit",
    )


def _run(args: argparse.Namespace) -> int:
    import sys

    from satavoid.sweep.runner import read_records, run_sweep
    from satavoid.sweep.spec import load_sweep

    spec = load_sweep(args.sweep_file, out_dir=args.out_dir, report_dir=args.report_dir)
    if args.list:
        recs = read_records(spec)
        for t in spec.trials:
            print(
                f"{t.trial_id}  {t.setting:<30} seed {t.seed:<10} "
                f"{recs.get(t.trial_id, {}).get('status', '-')}"
            )
        return 0
    if args.summary_only:
        from satavoid.sweep.stats import summary_records, write_summary

        # the trial records, and for a trial whose folder is gone, the scores the last
        # summary kept of it
        on_disk = read_records(spec)
        kept = {k: v for k, v in summary_records(spec).items() if k not in on_disk}
        recs = {**kept, **on_disk}
        if not recs:
            print(
                f"satavoid sweep: error: no trial records under {spec.out_dir / 'results'}, "
                f"and no kept records in {spec.report_dir / 'summary.json'}",
                file=sys.stderr,
            )
            return 1
        write_summary(spec, recs)
        print(
            f"summary of {len(recs)} recorded trials ({len(on_disk)} from "
            f"{spec.out_dir / 'results'}, {len(kept)} kept in the last summary) -> "
            f"{spec.report_dir}"
        )
        return 0
    from satavoid.tracking import TrackingError

    try:
        res = run_sweep(
            spec,
            address=args.address,
            tracking_uri=args.tracking_uri,
            log_mlflow=not args.no_mlflow,
            num_cpus=args.num_cpus,
        )
    except TrackingError as exc:
        print(f"satavoid sweep: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"sweep {spec.name}: {len(res.done)} run, {len(res.skipped)} skipped (finished "
        f"before), {len(res.failed)} failed, in {res.wall_s:.0f} s; records in "
        f"{spec.out_dir / 'results'}; summary in {spec.report_dir}"
        + (
            f"; MLflow parent run {res.parent_run_id} at {res.tracking_uri}"
            if res.parent_run_id
            else ""
        )
    )
    for tid in res.failed:
        print(f"  failed: {tid}", file=sys.stderr)
    return 1 if res.failed else 0


register(
    Subcommand(
        "sweep",
        "seed studies and params sweeps as Ray tasks, tracked in MLflow, summarised "
        "with rliable statistics (docs/sweeps.md)",
        _options,
        _run,
        description="Run a sweep file's trials (train, then evaluate on the eval blueprints) as "
        "Ray tasks, skipping finished ones; log a parent MLflow run and one child run per "
        "trial; write mean / IQM / worst-seed / probability-of-improvement tables and a figure "
        "(docs/sweeps.md). The params come from the sweep file's base_params, not --params.",
        params_help="unused (the sweep file names its base params)",
    )
)
