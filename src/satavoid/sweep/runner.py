"""The sweep driver: check the tracking store, start or join Ray, run the unfinished trials as
Ray tasks, record each result, summarise.

Records: <out_dir>/results/<trial id>.json, written by the driver (atomically) from what each
task returns, or, once a trial has exhausted its retries, a record with status "failed" and
the error. A rerun skips the trials whose record says "done"; the others (failed, never run,
interrupted) run again and resume from their checkpoints. The summary (satavoid.sweep.stats)
is computed from these records alone.

Ray: without an address, a local Ray started for the sweep (and stopped after it); with
--address, `ray.init(address=...)` joins that cluster as it is. Each trial is a task with
num_cpus=resources.num_cpus, max_retries=max_retries and retry_exceptions=True: a trial that
raises, or whose worker process or node dies, is retried (elsewhere when its node is gone)
up to max_retries times, then recorded failed; the sweep goes on with the others.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from satavoid.fileio import atomic_write_json
from satavoid.sweep.spec import SweepSpec, Trial

PARENT_ROLE_TAG = "sweep_role"


@dataclass
class SweepResult:
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    parent_run_id: str | None = None
    tracking_uri: str | None = None
    wall_s: float = 0.0
    summary: Any = None


def results_dir(spec: SweepSpec) -> Path:
    return spec.out_dir / "results"


def read_records(spec: SweepSpec) -> dict[str, dict]:
    """The recorded result of each of the sweep's trials that has one."""
    out = {}
    d = results_dir(spec)
    for t in spec.trials:
        p = d / f"{t.trial_id}.json"
        if p.exists():
            out[t.trial_id] = json.loads(p.read_text())
    return out


def resolve_tracking_uri(spec: SweepSpec, uri: str | None) -> str:
    """--tracking-uri, else the base params' tracking.tracking_uri, else $MLFLOW_TRACKING_URI,
    else the project's sqlite store (satavoid.tracking.tracking_uri), made absolute."""
    from satavoid.tracking import project_root

    if uri:
        return uri
    base = spec.trials[0].params()
    if base.tracking.tracking_uri:
        return base.tracking.tracking_uri
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return os.environ["MLFLOW_TRACKING_URI"]
    return f"sqlite:///{project_root(spec.root) / 'mlflow.db'}"


def check_store(spec: SweepSpec, uri: str, timeout_s: float | None = None) -> None:
    """satavoid.tracking.check_tracking on `uri` (TrackingError naming it, within the base
    params' tracking.timeout_s)."""
    from satavoid.config import parse_params
    from satavoid.tracking import check_tracking

    t = spec.trials[0]
    data = json.loads(json.dumps(t.params_data))
    data["tracking"]["tracking_uri"] = uri
    if timeout_s is not None:
        data["tracking"]["timeout_s"] = timeout_s
    check_tracking(parse_params(data, "sweep tracking", root=t.root))


def _experiment(client, name: str, uri: str) -> str:
    from satavoid.tracking import _folder_name, local_artifact_root

    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    root = local_artifact_root(uri)
    loc = None if root is None else str(root / _folder_name(name))
    try:
        return client.create_experiment(name, artifact_location=loc)
    except Exception:  # created meanwhile by another driver
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def parent_run(client, exp_id: str, spec: SweepSpec, commit: str) -> str:
    """The sweep's parent run: reused across reruns (one per sweep name and experiment)."""
    runs = client.search_runs(
        [exp_id],
        filter_string=f"tags.sweep = '{spec.name}' and tags.{PARENT_ROLE_TAG} = 'parent'",
        max_results=10,
    )
    if runs:
        rid = runs[0].info.run_id
        for extra in runs[1:]:
            client.delete_run(extra.info.run_id)
        client.update_run(rid, status="RUNNING")
        client.set_tag(rid, "git_commit", commit)
        return rid
    run = client.create_run(
        exp_id,
        run_name=f"sweep-{spec.name}",
        tags={
            "sweep": spec.name,
            PARENT_ROLE_TAG: "parent",
            "git_commit": commit,
            "sweep_file": str(spec.path),
            "algorithms": ",".join(spec.algorithms),
        },
    )
    rid = run.info.run_id
    client.log_param(rid, "seeds", json.dumps(list(spec.seeds)))
    client.log_param(rid, "settings", json.dumps([n for n, _ in spec.settings])[:6000])
    client.log_param(rid, "trials", str(len(spec.trials)))
    return rid


def _payload(spec: SweepSpec, t: Trial, tracking: dict | None, commit: str) -> dict:
    return {
        "trial_id": t.trial_id,
        "setting": t.setting,
        "seed": t.seed,
        "overrides": t.overrides,
        "params_data": t.params_data,
        "root": t.root,
        "sweep": spec.name,
        "algorithms": list(spec.algorithms),
        "out_dir": str(spec.out_dir),
        "tracking": tracking,
        "git_commit": commit,
    }


def _error_text(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    cause = getattr(exc, "cause", None)
    if cause is not None:
        text = f"{type(cause).__name__}: {cause}"
    return f"{type(exc).__name__}: {text}"[:4000]


def _ray_init(address: str | None, num_cpus: int | None) -> bool:
    """Start (address None) or join Ray; True when this call started it."""
    import ray

    if ray.is_initialized():
        return False
    kw: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "configure_logging": False,
    }
    if address:
        ray.init(address=address, **kw)
    else:
        ray.init(address="local", num_cpus=num_cpus, **kw)  # never an existing cluster
    return True


def run_sweep(
    spec: SweepSpec,
    address: str | None = None,
    tracking_uri: str | None = None,
    log_mlflow: bool = True,
    num_cpus: int | None = None,
    progress: bool = True,
    trial_fn: Callable[[dict], dict] | None = None,
    summarize: bool = True,
) -> SweepResult:
    """Run the sweep's unfinished trials; see the module docstring. `trial_fn` replaces
    satavoid.sweep.trial.run_trial (tests inject failures with it)."""
    t_start = time.perf_counter()
    res = SweepResult()
    records = read_records(spec)
    todo = [t for t in spec.trials if records.get(t.trial_id, {}).get("status") != "done"]
    res.skipped = [t.trial_id for t in spec.trials if t not in todo]

    tracking = None
    commit = "unknown"
    client = None
    if log_mlflow:
        from mlflow import MlflowClient

        uri = resolve_tracking_uri(spec, tracking_uri)
        check_store(spec, uri)  # before any trial starts: TrackingError naming the URI
        commit = git_commit(spec.root)
        client = MlflowClient(tracking_uri=uri)
        exp_id = _experiment(client, spec.experiment, uri)
        res.parent_run_id = parent_run(client, exp_id, spec, commit)
        res.tracking_uri = uri
        tracking = {"uri": uri, "experiment_id": exp_id, "parent_run_id": res.parent_run_id}
    rdir = results_dir(spec)
    rdir.mkdir(parents=True, exist_ok=True)

    if todo:
        import ray

        from satavoid.sweep.trial import run_trial

        fn = trial_fn or run_trial
        started = _ray_init(address, num_cpus)
        try:
            remote = ray.remote(fn).options(
                num_cpus=spec.num_cpus, max_retries=spec.max_retries, retry_exceptions=True
            )
            refs = {remote.remote(_payload(spec, t, tracking, commit)): t for t in todo}
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=len(refs), desc=f"sweep[{spec.name}]", unit="trial")
            pending = list(refs)
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                t = refs[ready[0]]
                try:
                    rec = ray.get(ready[0])
                    res.done.append(t.trial_id)
                except Exception as exc:  # noqa: BLE001 (recorded, the sweep goes on)
                    rec = {
                        "trial_id": t.trial_id,
                        "sweep": spec.name,
                        "setting": t.setting,
                        "seed": t.seed,
                        "overrides": t.overrides,
                        "status": "failed",
                        "algorithms": list(spec.algorithms),
                        "attempts": spec.max_retries + 1,
                        "error": _error_text(exc),
                        "traceback": "".join(traceback.format_exception_only(exc))[-4000:],
                    }
                    res.failed.append(t.trial_id)
                atomic_write_json(rdir / f"{t.trial_id}.json", rec)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(done=len(res.done), failed=len(res.failed))
            if bar is not None:
                bar.close()
        finally:
            if started:
                ray.shutdown()

    if client is not None:
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        n_done = sum(1 for r in read_records(spec).values() if r.get("status") == "done")
        client.log_batch(
            res.parent_run_id,
            metrics=[
                Metric("trials_done", float(n_done), ts, 0),
                Metric("trials_failed", float(len(spec.trials) - n_done), ts, 0),
            ],
        )
        client.set_terminated(
            res.parent_run_id, status="FINISHED" if n_done == len(spec.trials) else "FAILED"
        )
    if summarize:
        from satavoid.sweep.stats import write_summary

        res.summary = write_summary(spec, read_records(spec))
    res.wall_s = time.perf_counter() - t_start
    return res


def git_commit(root: Path) -> str:
    """The checkout's HEAD commit, read from .git (no git process), else
    satavoid.tracking.git_commit() (the working directory's), else "unknown"."""
    for d in (root, *root.parents):
        git = d / ".git"
        if git.is_file():  # a worktree: "gitdir: <path>"
            text = git.read_text().strip()
            git = Path(text.split(":", 1)[1].strip()) if text.startswith("gitdir:") else git
        if not (git / "HEAD").is_file():
            continue
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref:"):
            return head
        ref = head.split(":", 1)[1].strip()
        for base in (git, Path(str(git).split("/worktrees/")[0])):
            if (base / ref).is_file():
                return (base / ref).read_text().strip()
            packed = base / "packed-refs"
            if packed.is_file():
                for line in packed.read_text().splitlines():
                    if line.endswith(" " + ref):
                        return line.split()[0]
        break
    from satavoid.tracking import git_commit as cwd_commit

    return cwd_commit()
