"""MLflow helpers: one tracking store for every run, wherever DVC runs the stage.

The store is an absolute sqlite URI at the repo root by default. `dvc exp run --temp/--queue`
runs stages in a copy under .dvc/tmp/exps/...; the store must not follow the copy, so the
root is found by walking up past `.dvc/tmp/exps` to the real project.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from satavoid.config import Params

EVAL_RUN_FILE = "reports/mlflow_eval_run.json"


def project_root(start: Path | None = None) -> Path:
    """The real project root, also from inside a DVC experiment's temporary copy."""
    here = (start or Path.cwd()).resolve()
    parts = here.parts
    for i in range(len(parts) - 2):
        if parts[i] == ".dvc" and parts[i + 1] == "tmp" and parts[i + 2] == "exps":
            return Path(*parts[:i])
    for p in (here, *here.parents):
        if (p / "dvc.yaml").exists() and (p / "params.yaml").exists():
            return p
    return here


def tracking_uri(params: Params) -> str:
    if params.tracking.tracking_uri:
        return params.tracking.tracking_uri
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{project_root() / 'mlflow.db'}"


def git_commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=10, check=False)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def dvc_experiment_name() -> str:
    """DVC sets DVC_EXP_NAME for `dvc exp run`; a plain `dvc repro` has none."""
    return os.environ.get("DVC_EXP_NAME", "workspace")


def _flat_params(params: Params) -> dict[str, str]:
    out = {}
    for k, v in params.flat().items():
        s = json.dumps(v) if not isinstance(v, str) else v
        out[k] = s[:6000]
    return out


@contextlib.contextmanager
def start_run(params: Params, stage: str, run_name: str | None = None) -> Iterator[Any]:
    """An MLflow run tagged with commit, DVC experiment, stage and params hash."""
    import mlflow

    mlflow.set_tracking_uri(tracking_uri(params))
    mlflow.set_experiment(params.tracking.experiment_name)
    tags = {
        "git_commit": git_commit(),
        "dvc_experiment": dvc_experiment_name(),
        "stage": stage,
        "params_hash": params.hash(),
    }
    with mlflow.start_run(run_name=run_name or f"{stage}-{tags['dvc_experiment']}",
                          tags=tags) as run:
        flat = _flat_params(params)
        items = list(flat.items())
        for i in range(0, len(items), 100):
            mlflow.log_params(dict(items[i : i + 100]))
        yield run


def log_metrics_flat(metrics: dict[str, Any], step: int | None = None, prefix: str = "") -> None:
    """Log a nested dict of numbers as dotted MLflow metrics (non-numbers are skipped)."""
    import mlflow

    flat: dict[str, float] = {}

    def walk(p: str, o: Any) -> None:
        if isinstance(o, dict):
            for k, v in o.items():
                walk(f"{p}.{k}" if p else str(k), v)
        elif isinstance(o, bool):
            flat[p] = float(o)
        elif isinstance(o, int | float):
            flat[p] = float(o)

    walk(prefix, metrics)
    if flat:
        mlflow.log_metrics(flat, step=step)
