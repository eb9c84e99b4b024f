"""One sweep trial, as a Ray task runs it: train every algorithm, evaluate on the eval
blueprints, log the MLflow child run, return the result record.

Everything a trial writes lives in its own folder <out_dir>/trials/<trial id>/:
  blueprints come from <out_dir>/blueprints/<blueprint params hash>/ (built once, atomically,
  shared by the trials that have the same scenario), models/<algo>/ (training's outputs),
  work/<algo>/ (training's resume checkpoints: a trial killed mid-training resumes there, on
  the same node or, with a shared out_dir, on another), eval/metrics.json, attempts.jsonl (one
  line per attempt: host, pid, Ray node), train-mlflow.db (the training stages' own MLflow
  runs, private to the trial: only the sweep's child run goes to the shared store).

The child run (tags sweep, sweep_trial_id, seed, setting, git_commit, mlflow.parentRunId) is
created only after training and evaluation are complete and is tagged sweep_complete=true
last, then FINISHED. Before logging, any earlier run of the same trial id that is not complete
(an attempt killed while logging) is deleted; a complete one is reused as it is. A rerun
therefore never leaves a duplicate or a half-logged run.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import socket
import time
import zipfile
from pathlib import Path

from satavoid.fileio import atomic_write_json

RESULT = "result.json"
ATTEMPTS = "attempts.jsonl"
COMPLETE_TAG = "sweep_complete"
TRIAL_TAG = "sweep_trial_id"


def weights_sha256(model_zip: str | Path) -> str:
    """Hash of the policy's tensors (names, dtypes, shapes, values) in an SB3 zip: equal
    weights give equal hashes, whatever the zip's timestamps."""
    import torch

    with zipfile.ZipFile(model_zip) as zf:
        state = torch.load(io.BytesIO(zf.read("policy.pth")), map_location="cpu", weights_only=True)
    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def _node_id() -> str:
    try:
        import ray

        if ray.is_initialized():
            return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 (informational only)
        pass
    return ""


def _record_attempt(trial_dir: Path) -> int:
    trial_dir.mkdir(parents=True, exist_ok=True)
    path = trial_dir / ATTEMPTS
    n = len(path.read_text().splitlines()) if path.exists() else 0
    line = json.dumps(
        {
            "attempt": n + 1,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "node_id": _node_id(),
            "started_unix_s": round(time.time(), 3),
        }
    )
    with open(path, "a") as fh:  # informational log (not an output the results depend on)
        fh.write(line + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    return n + 1


def ensure_blueprints(params, cache_root: Path) -> Path:
    """The blueprints of `params` under cache_root/<hash>/, built once (concurrent builders
    each build privately; the first rename wins, the others drop theirs)."""
    from satavoid.scenario.store import BLUEPRINT_PARAM_KEYS, build_all

    final = cache_root / params.hash(BLUEPRINT_PARAM_KEYS)
    if (final / "manifest.json").exists():
        return final
    mine = cache_root / f".{final.name}.build-{socket.gethostname()}-{os.getpid()}"
    shutil.rmtree(mine, ignore_errors=True)
    build_all(params, mine, progress=False)
    try:
        os.rename(mine, final)
    except OSError:  # built meanwhile by another trial: same params, same bytes
        shutil.rmtree(mine, ignore_errors=True)
        if not (final / "manifest.json").exists():
            raise
    return final


def _numbers(metrics: dict, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in metrics.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_numbers(v, key))
        elif isinstance(v, bool):
            out[key] = float(v)
        elif isinstance(v, int | float):
            out[key] = float(v)
    return out


def find_trial_runs(client, experiment_id: str, trial_id: str) -> list:
    return client.search_runs(
        [experiment_id], filter_string=f"tags.{TRIAL_TAG} = '{trial_id}'", max_results=100
    )


def log_child_run(tracking: dict, payload: dict, params, metrics: dict, trial_dir: Path) -> str:
    """The trial's MLflow child run, logged whole (see the module docstring); its id."""
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param

    client = MlflowClient(tracking_uri=tracking["uri"])
    exp_id, tid = tracking["experiment_id"], payload["trial_id"]
    keep = None
    for r in find_trial_runs(client, exp_id, tid):
        complete = r.data.tags.get(COMPLETE_TAG) == "true" and r.info.status == "FINISHED"
        if complete and keep is None:
            keep = r.info.run_id
        else:  # half-logged (an attempt killed while logging) or a duplicate
            client.delete_run(r.info.run_id)
    if keep is not None:
        return keep
    tags = {
        "mlflow.parentRunId": tracking["parent_run_id"],
        "sweep": payload["sweep"],
        TRIAL_TAG: tid,
        "seed": str(payload["seed"]),
        "setting": payload["setting"],
        "git_commit": payload.get("git_commit", "unknown"),
        "algorithms": ",".join(payload["algorithms"]),
        "params_hash": params.hash(),
        "host": socket.gethostname(),
        COMPLETE_TAG: "false",
    }
    run = client.create_run(
        exp_id, run_name=f"{payload['setting']}-seed{payload['seed']}", tags=tags
    )
    rid = run.info.run_id
    flat = {f"set.{k}": json.dumps(v) for k, v in payload["overrides"].items()}
    flat.update({"seed": str(payload["seed"]), "setting": payload["setting"], "trial_id": tid})
    for k, v in params.flat().items():
        if not k.startswith("tracking."):
            flat.setdefault(k, (v if isinstance(v, str) else json.dumps(v))[:6000])
    items = [Param(k, v) for k, v in flat.items()]
    for i in range(0, len(items), 100):
        client.log_batch(rid, params=items[i : i + 100])
    ts = int(time.time() * 1000)
    mets = [Metric(k, v, ts, 0) for k, v in _numbers(metrics).items()]
    for i in range(0, len(mets), 500):
        client.log_batch(rid, metrics=mets[i : i + 500])
    client.log_artifact(rid, str(trial_dir / "eval" / "metrics.json"))
    for algo in payload["algorithms"]:
        client.log_artifact(
            rid, str(trial_dir / "models" / algo / "model.zip"), artifact_path=f"model/{algo}"
        )
    client.set_tag(rid, COMPLETE_TAG, "true")
    client.set_terminated(rid, status="FINISHED")
    return rid


def run_trial(payload: dict) -> dict:
    """Run one trial (payload: trial fields, sweep, algorithms, out_dir, tracking, git_commit)
    and return its result record. Re-entrant: a finished trial returns its record, an
    interrupted one resumes from its checkpoints."""
    from satavoid.config import parse_params

    t0 = time.perf_counter()
    out_dir = Path(payload["out_dir"])
    tid = payload["trial_id"]
    trial_dir = out_dir / "trials" / tid
    attempt = _record_attempt(trial_dir)
    done = trial_dir / RESULT
    if done.exists():
        rec = json.loads(done.read_text())
        if rec.get("status") == "done":
            return rec
    params = parse_params(payload["params_data"], f"trial {tid}", root=payload["root"]).with_root(
        payload["root"]
    )
    # the training stages log to a store private to the trial, never to the shared one
    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{trial_dir / 'train-mlflow.db'}"
    bp_dir = ensure_blueprints(params, out_dir / "blueprints")
    import importlib

    weights = {}
    for algo in payload["algorithms"]:
        models = trial_dir / "models" / algo
        sel = models / "selected.json"
        if not (sel.exists() and json.loads(sel.read_text()).get("params_hash") == params.hash()):
            train = importlib.import_module(f"satavoid.training.{algo}").train
            train(
                params,
                out_dir=models,
                work_dir=trial_dir / "work" / algo,
                resume=True,
                verbose=False,
            )
        weights[algo] = weights_sha256(models / "model.zip")
    from satavoid.evaluation.evaluate import run as evaluate

    ev = trial_dir / "eval"
    metrics = evaluate(
        params,
        blueprint_dir=bp_dir,
        models_dir=trial_dir / "models",
        metrics_path=ev / "metrics.json",
        headline_path=ev / "headline.json",
        episodes_path=ev / "episodes.parquet",
        telemetry_dir=ev / "telemetry",
        cdm_dir=ev / "cdm",
        log_mlflow=False,
        progress=False,
    )
    metrics = json.loads((ev / "metrics.json").read_text())  # as recorded (JSON floats)
    run_id = None
    if payload.get("tracking"):
        run_id = log_child_run(payload["tracking"], payload, params, metrics, trial_dir)
    rec = {
        "trial_id": tid,
        "sweep": payload["sweep"],
        "setting": payload["setting"],
        "seed": payload["seed"],
        "overrides": payload["overrides"],
        "algorithms": list(payload["algorithms"]),
        "status": "done",
        "metrics": metrics,
        "weights_sha256": weights,
        "params_hash": params.hash(),
        "mlflow_run_id": run_id,
        "attempt": attempt,
        "host": socket.gethostname(),
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    atomic_write_json(done, rec)
    return rec
