"""MLflow helpers: one tracking store for every run, wherever DVC runs the stage.

The store is an absolute sqlite URI at the repo root by default. `dvc exp run --temp/--queue`
runs stages in a copy under .dvc/tmp/exps/...; the store must not follow the copy, so the
root is found by walking up past `.dvc/tmp/exps` to the real project.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import sqlite3
import subprocess
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from satavoid import simd
from satavoid.config import Params

EVAL_RUN_FILE = "reports/mlflow_eval_run.json"


class TrackingError(RuntimeError):
    """The MLflow tracking store cannot be used; the message names tracking.tracking_uri."""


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


def _where(params: Params) -> str:
    if params.tracking.tracking_uri:
        return "tracking.tracking_uri in params.yaml"
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return "$MLFLOW_TRACKING_URI (tracking.tracking_uri is null)"
    return "the default (tracking.tracking_uri is null)"


def _sqlite_path(uri: str) -> Path | None:
    """The database file of a sqlite:/// URI (None: in memory or no path)."""
    path = uri[len("sqlite:///"):] if uri.startswith("sqlite:///") else None
    if not path or path == ":memory:":
        return None
    return Path("/" + path.lstrip("/")) if uri.startswith("sqlite:////") else Path(path)


def _local_store_problem(uri: str) -> str | None:
    """For a sqlite or file store: why it cannot be written, or None."""
    parsed = urllib.parse.urlparse(uri)
    if parsed.scheme == "sqlite":
        db = _sqlite_path(uri)
        if db is None:
            return None
        target = db if db.exists() else db.parent
    elif parsed.scheme in ("", "file"):
        target = Path(parsed.path if parsed.scheme == "file" else uri)
        while not target.exists() and target != target.parent:
            target = target.parent
    else:
        return None
    if not target.exists():
        return f"{target} does not exist"
    folder = target if target.is_dir() else target.parent
    try:  # a real write: os.access says yes to root on folders it cannot write
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"cannot write in {folder} ({exc.strerror or exc})"
    if parsed.scheme == "sqlite" and target.is_file():
        try:
            con = sqlite3.connect(f"file:{target}?mode=rw", uri=True, timeout=1.0)
            try:
                con.execute("BEGIN IMMEDIATE")
                con.rollback()
            finally:
                con.close()
        except sqlite3.Error as exc:
            return f"{target} cannot be written by sqlite ({exc})"
    return None


def _probe(uri: str, timeout_s: float) -> str | None:
    """Ask the store for one experiment in a worker thread; why it failed, or None."""
    from mlflow import MlflowClient  # imported untimed: loading the package is no answer

    result: dict[str, Any] = {}

    def work() -> None:
        try:
            MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
            result["ok"] = True
        except Exception as exc:  # noqa: BLE001 (reported to the user)
            result["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"

    t = threading.Thread(target=work, name="mlflow-probe", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        return f"no answer within {timeout_s:g} s"
    return result.get("error")


def _http_problem(uri: str, timeout_s: float) -> str | None:
    import requests

    try:
        r = requests.get(uri.rstrip("/") + "/health", timeout=timeout_s)
    except requests.RequestException as exc:
        return f"{type(exc).__name__}: {str(exc)[:300]}"
    if r.status_code != 200:
        return f"GET /health answered HTTP {r.status_code}"
    return None


def configure_client(params: Params) -> None:
    """Give the MLflow client a time limit (its defaults retry for minutes)."""
    t = params.tracking.timeout_s
    os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"] = str(max(1, int(round(t))))
    os.environ["MLFLOW_HTTP_REQUEST_MAX_RETRIES"] = "1"
    os.environ["MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR"] = "1"


# a local sqlite store that does not exist yet: MLflow creates its schema (some 40
# migrations) on first use, which takes longer than an answer on a loaded machine
NEW_SQLITE_STORE_S = 60.0


@contextlib.contextmanager
def _folder_lock(folder: Path | None) -> Iterator[None]:
    """An exclusive flock on `folder` (None: no lock). Stages that `satavoid repro` runs at
    the same time probe a local sqlite store one after another: the first creates its
    schema, the others find it made (two schema creations at once collide)."""
    if folder is None or not folder.is_dir():
        yield
        return
    import fcntl

    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _sqlite_db(uri: str) -> Path | None:
    """The database file of a local sqlite store URI; None for any other store."""
    return _sqlite_path(uri) if urllib.parse.urlparse(uri).scheme == "sqlite" else None


def _store_lock(uri: str):
    """`_folder_lock` on a local sqlite store's folder (any other store: no lock)."""
    db = _sqlite_db(uri)
    return _folder_lock(db.parent if db is not None else None)


def check_tracking(params: Params) -> str:
    """Check that the tracking store answers and can be written, within
    tracking.timeout_s (a new local sqlite store: at least NEW_SQLITE_STORE_S, its schema is
    created on first use); raise TrackingError naming the URI and where it came from.
    Returns the URI. Call it before a stage changes any output."""
    uri = tracking_uri(params)
    t = params.tracking.timeout_s
    configure_client(params)
    t0 = time.monotonic()
    scheme = urllib.parse.urlparse(uri).scheme
    problem = _local_store_problem(uri)
    if problem is None and scheme in ("http", "https"):
        problem = _http_problem(uri, t)
    if problem is None:
        wait = max(0.5, t - (time.monotonic() - t0))
        db = _sqlite_db(uri)
        with _store_lock(uri):
            if db is not None and not db.is_file():
                wait = max(wait, NEW_SQLITE_STORE_S)  # its first use creates the schema
            problem = _probe(uri, wait)
    if problem is not None:
        raise TrackingError(
            f"MLflow tracking store {uri} (from {_where(params)}) is not usable: {problem}. "
            "Fix or change tracking.tracking_uri (or MLFLOW_TRACKING_URI), or run the stage "
            "script with --no-mlflow where it has one; nothing was changed.")
    return uri


def pid_alive(pid: int) -> bool:
    """Whether process `pid` exists (on this host)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fail_stale_runs(params: Params, stage: str) -> list[str]:
    """Mark FAILED the runs of `stage` still RUNNING although the process that started them
    on this host is gone (killed with SIGKILL, machine crash). Returns their ids."""
    import mlflow

    client = mlflow.MlflowClient()
    exp = client.get_experiment_by_name(params.tracking.experiment_name)
    if exp is None:
        return []
    host = socket.gethostname()
    runs = client.search_runs(
        [exp.experiment_id],
        filter_string=f"attributes.status = 'RUNNING' and tags.stage = '{stage}' "
                      f"and tags.host = '{host}'",
        max_results=200)
    stale = []
    for r in runs:
        try:
            pid = int(r.data.tags.get("pid", ""))
        except ValueError:
            continue
        if pid != os.getpid() and not pid_alive(pid):
            client.set_tag(r.info.run_id, "failure", "process gone (killed); marked by a later run")
            client.set_terminated(r.info.run_id, status="FAILED")
            stale.append(r.info.run_id)
    return stale


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """SIGTERM (what `kill`, DVC's queue and CI send) unwinds like Ctrl-C, so the run is
    closed as FAILED and temporary outputs are cleaned, instead of dying RUNNING."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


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


ARTIFACTS_DIR = "mlartifacts"


def local_artifact_root(uri: str) -> Path | None:
    """For a local sqlite store (sqlite:///<file>): <the db's folder>/mlartifacts, the root
    of the artifact locations `set_experiment` gives the experiments it creates. None for
    any other store (a server decides, e.g. mlflow-artifacts:/ with --artifacts-destination)."""
    if not uri.startswith("sqlite:///"):
        return None
    path = urllib.parse.urlsplit(uri).path[1:] if uri.startswith("sqlite:////") else \
        uri[len("sqlite:///"):].split("?", 1)[0]
    if not path or path == ":memory:":
        return None
    return Path(path).resolve().parent / ARTIFACTS_DIR


def _folder_name(name: str) -> str:
    safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in name).strip(".")
    return safe or "experiment"


def set_experiment(params: Params) -> Any:
    """Make tracking.experiment_name the active experiment, creating it if needed; returns it.

    A local sqlite store's experiments are created with their artifacts in
    <db folder>/mlartifacts/<experiment name>, beside the database, instead of MLflow's
    default ./mlruns of the working directory the first run happened to start in (a
    `dvc exp run --temp` copy, deleted afterwards). MLflow records that location absolute:
    without a server every local location, a relative one too, is resolved against the
    working directory when the experiment is created and stored as an absolute path, and
    every run's and logged model's artifact URI is derived from it, so a local sqlite store
    cannot be moved. A movable store is a served one: `mlflow server --backend-store-uri
    sqlite:///mlflow.db --artifacts-destination ./mlartifacts` started in the store folder;
    experiments created through it get mlflow-artifacts:/<id> locations, which the server
    resolves against its --artifacts-destination (README, "Tracking"). Experiments that
    exist keep their location (MLflow cannot change it)."""
    import mlflow
    from mlflow.exceptions import MlflowException

    name = params.tracking.experiment_name
    client = mlflow.MlflowClient()
    if client.get_experiment_by_name(name) is None:
        root = local_artifact_root(mlflow.get_tracking_uri())
        location = None if root is None else str(root / _folder_name(name))
        try:
            client.create_experiment(name, artifact_location=location)
        except MlflowException as exc:  # created meanwhile by a concurrent stage
            if client.get_experiment_by_name(name) is None:
                raise TrackingError(f"cannot create MLflow experiment {name!r} "
                                    f"(tracking.experiment_name): {exc}") from exc
    return mlflow.set_experiment(name)


@contextlib.contextmanager
def start_run(params: Params, stage: str, run_name: str | None = None) -> Iterator[Any]:
    """An MLflow run tagged with commit, DVC experiment, stage and params hash."""
    import mlflow

    configure_client(params)
    uri = tracking_uri(params)
    mlflow.set_tracking_uri(uri)
    with _store_lock(uri):  # first use: the schema
        set_experiment(params)
    fail_stale_runs(params, stage)
    tags = {
        "git_commit": git_commit(),
        "dvc_experiment": dvc_experiment_name(),
        "stage": stage,
        "params_hash": params.hash(),
        "host": socket.gethostname(),
        "pid": str(os.getpid()),
        "simd": simd.summary(),  # the SIMD level the numbers were computed at
    }
    with sigterm_raises(), mlflow.start_run(
            run_name=run_name or f"{stage}-{tags['dvc_experiment']}", tags=tags) as run:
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
