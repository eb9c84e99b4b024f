"""Seed studies and sweeps on Ray, tracked in MLflow, summarised with rliable statistics.

    satavoid sweep sweeps/<name>.yaml [--address RAY_ADDRESS] [--tracking-uri URI]
    satavoid sweep sweeps/<name>.yaml --summary-only
    python -m satavoid.sweep.server start|stop --dir .cache/tracking

Modules: `spec` (the sweep file, its trials and their ids), `trial` (one trial: train, then
evaluate on the fixed eval blueprints; its MLflow child run), `runner` (the Ray driver and the
trial records), `stats` (mean, IQM with stratified-bootstrap intervals, worst seed,
probability of improvement; tables and a figure), `server` (PostgreSQL + `mlflow server` for
a shared tracking store), `cli` (the `satavoid sweep` subcommand). docs/sweeps.md has the
file format and the multi-node recipe. This package imports nothing heavy at import time.
"""
