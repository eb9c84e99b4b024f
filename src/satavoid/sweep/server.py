"""A shared MLflow tracking server on PostgreSQL, in one folder (default .cache/tracking).

    python -m satavoid.sweep.server start --dir .cache/tracking [--host 127.0.0.1]
    python -m satavoid.sweep.server stop --dir .cache/tracking
    python -m satavoid.sweep.server status --dir .cache/tracking

start: `initdb` a PostgreSQL cluster into <dir>/pgdata (first time only; trust
authentication, bound to --host only), start it with `pg_ctl` on a free port, create the
database `mlflow`, start `mlflow server` with that backend store (postgresql://...) and
<dir>/artifacts as the artifact destination (served: clients upload through the server, so
workers need nothing but its URI), on a free port of --host; print the tracking URI and write
it to <dir>/server.json. stop: stop both. The store survives stop/start (the URI's port may
change). Under root, PostgreSQL (which refuses to run as root) runs as the `postgres` user,
which must be able to reach <dir>. Binaries: $PG_BIN, else PATH, else
/usr/lib/postgresql/<version>/bin.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from satavoid.fileio import atomic_write_json
from satavoid.tracking import pid_alive

STATE = "server.json"
DB_USER = "satavoid"
DB_NAME = "mlflow"


class ServerError(RuntimeError):
    pass


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def pg_bin(name: str) -> str:
    env = os.environ.get("PG_BIN")
    if env and (Path(env) / name).exists():
        return str(Path(env) / name)
    found = shutil.which(name)
    if found:
        return found
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if (Path(d) / name).exists():
            return str(Path(d) / name)
    raise ServerError(
        f"PostgreSQL's {name} not found (set PG_BIN to its bin folder, or install PostgreSQL 15)"
    )


def _as_pg_user(cmd: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return cmd
    if shutil.which("runuser") is None:
        raise ServerError(
            "running as root: PostgreSQL must run as another user, and runuser is not available"
        )
    return ["runuser", "-u", "postgres", "--", *cmd]


def _chown_pg(path: Path) -> None:
    if os.geteuid() == 0:
        import pwd

        pw = pwd.getpwnam("postgres")
        os.chown(path, pw.pw_uid, pw.pw_gid)


def _run(cmd: list[str], what: str, timeout_s: float = 120.0) -> str:
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    if p.returncode != 0:
        raise ServerError(f"{what} failed ({' '.join(cmd)}):\n{p.stdout[-2000:]}{p.stderr[-2000:]}")
    return p.stdout


def _wait_http(url: str, timeout_s: float, proc: subprocess.Popen | None = None) -> None:
    import requests

    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc is not None and proc.poll() is not None:
            raise ServerError(f"mlflow server exited with status {proc.returncode}")
        try:
            if requests.get(url, timeout=2).status_code == 200:
                return
        except requests.RequestException:
            pass
        time.sleep(0.5)
    raise ServerError(f"{url} did not answer within {timeout_s:g} s")


def read_state(folder: str | Path) -> dict | None:
    p = Path(folder) / STATE
    return json.loads(p.read_text()) if p.exists() else None


def start(folder: str | Path, host: str = "127.0.0.1", timeout_s: float = 90.0) -> dict:
    """Start PostgreSQL and the MLflow server (see the module docstring); returns the state
    ({"uri", "backend_store_uri", "pg_port", "mlflow_port", "mlflow_pid", ...})."""
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    state = read_state(folder)
    if state and pid_alive(state["mlflow_pid"]):
        return state  # already running
    pgdata = folder / "pgdata"
    run_dir = folder / "run"  # PostgreSQL's unix socket and lock
    for d in (pgdata, run_dir):
        d.mkdir(exist_ok=True)
        os.chmod(d, 0o700)
        _chown_pg(d)
    if os.geteuid() == 0:  # the postgres user must reach pgdata
        probe = subprocess.run(_as_pg_user(["test", "-w", str(pgdata)]), check=False)
        if probe.returncode != 0:
            raise ServerError(
                f"{pgdata}: not reachable by the postgres user (a parent "
                "folder is private); choose a --dir under a world-traversable "
                "folder"
            )
    log = folder / "postgres.log"
    log.touch()
    _chown_pg(log)
    if not (pgdata / "PG_VERSION").exists():
        _run(
            _as_pg_user(
                [
                    pg_bin("initdb"),
                    "-D",
                    str(pgdata),
                    "-U",
                    DB_USER,
                    "-A",
                    "trust",
                    "-E",
                    "UTF8",
                    "--no-locale",
                ]
            ),
            "initdb",
        )
    pg_port = free_port(host)
    opts = f"-p {pg_port} -c listen_addresses={host} -k {run_dir}"
    _run(
        _as_pg_user(
            [
                pg_bin("pg_ctl"),
                "-D",
                str(pgdata),
                "-l",
                str(log),
                "-o",
                opts,
                "-w",
                "-t",
                str(int(timeout_s)),
                "start",
            ]
        ),
        "pg_ctl start",
    )
    try:
        import psycopg2

        con = psycopg2.connect(
            host=host, port=pg_port, user=DB_USER, dbname="postgres", connect_timeout=10
        )
        con.autocommit = True
        with con.cursor() as cur:
            cur.execute("SELECT 1 FROM pg_database WHERE datname = %s", (DB_NAME,))
            if cur.fetchone() is None:
                cur.execute(f"CREATE DATABASE {DB_NAME}")
        con.close()
        backend = f"postgresql+psycopg2://{DB_USER}@{host}:{pg_port}/{DB_NAME}"
        artifacts = folder / "artifacts"
        artifacts.mkdir(exist_ok=True)
        port = free_port(host)
        mlog = open(folder / "mlflow-server.log", "ab")  # noqa: SIM115 (the server's log)
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "mlflow",
                "server",
                "--backend-store-uri",
                backend,
                "--artifacts-destination",
                str(artifacts),
                "--host",
                host,
                "--port",
                str(port),
                "--workers",
                "1",
            ],
            stdout=mlog,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            cwd=folder,
        )
        mlog.close()
        uri = f"http://{host}:{port}"
        try:
            _wait_http(uri + "/health", timeout_s, proc)
        except BaseException:
            _stop_mlflow(proc.pid)
            raise
    except BaseException:
        _pg_stop(pgdata)
        raise
    state = {
        "uri": uri,
        "backend_store_uri": backend,
        "artifacts": str(artifacts),
        "pg_port": pg_port,
        "mlflow_port": port,
        "mlflow_pid": proc.pid,
        "pgdata": str(pgdata),
        "host": host,
    }
    atomic_write_json(folder / STATE, state)
    return state


def _stop_mlflow(pid: int, timeout_s: float = 20.0) -> None:
    # the server was started in its own session: its process group id is its pid
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pid, signal.SIGTERM)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            done, _ = os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:  # not our child: poll it
            done = 0 if pid_alive(pid) else pid
        if done == pid or not pid_alive(pid):
            break
        time.sleep(0.2)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pid, signal.SIGKILL)


def _pg_stop(pgdata: Path) -> None:
    if (pgdata / "postmaster.pid").exists():
        subprocess.run(
            _as_pg_user([pg_bin("pg_ctl"), "-D", str(pgdata), "-m", "fast", "-w", "stop"]),
            capture_output=True,
            check=False,
            timeout=60,
        )


def stop(folder: str | Path) -> bool:
    """Stop the MLflow server and PostgreSQL started by `start` in `folder`; False when
    nothing was running."""
    folder = Path(folder).resolve()
    state = read_state(folder)
    pgdata = folder / "pgdata"
    running = False
    if state is not None:
        if pid_alive(state["mlflow_pid"]):
            running = True
            _stop_mlflow(state["mlflow_pid"])
        (folder / STATE).unlink(missing_ok=True)
    if (pgdata / "postmaster.pid").exists():
        running = True
        _pg_stop(pgdata)
    return running


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m satavoid.sweep.server", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("action", choices=("start", "stop", "status"))
    ap.add_argument(
        "--dir",
        default=".cache/tracking",
        help="the server's folder (PostgreSQL data, artifacts, logs; keep it out of git)",
    )
    ap.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (a reachable one for workers on other machines)",
    )
    args = ap.parse_args(argv)
    try:
        if args.action == "start":
            print(start(args.dir, args.host)["uri"])
        elif args.action == "stop":
            print("stopped" if stop(args.dir) else "nothing was running")
        else:
            st = read_state(args.dir)
            if st and pid_alive(st["mlflow_pid"]):
                print(st["uri"])
            else:
                print("not running")
                return 1
    except ServerError as exc:
        print(f"satavoid.sweep.server: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
