"""A throwaway Ray cluster on this machine: a head and N worker nodes, each a
`ray start --block` process, token-authenticated, bound to 127.0.0.1 (benchmarks, tests,
trying the --address path). Stopping sends SIGTERM to those processes, by pid: each stops
its own node's Ray processes; nothing else on the machine is touched.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from satavoid.sweep.server import free_port

AUTH_KEYS = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN")
# one token per process: Ray reads it once, when a driver first connects
_TOKEN = os.environ.get("RAY_AUTH_TOKEN") or secrets.token_hex(32)


def _ray() -> str:
    exe = Path(sys.executable).with_name("ray")
    return str(exe) if exe.exists() else "ray"


def wait_nodes(address: str, n: int, env: dict, timeout_s: float = 90.0) -> None:
    """Block until `n` nodes are alive (checked from a separate driver process)."""
    code = (
        "import ray, time, sys\n"
        f"ray.init(address={address!r}, include_dashboard=False, log_to_driver=False)\n"
        "t0 = time.time()\n"
        f"while sum(x['Alive'] for x in ray.nodes()) < {n}:\n"
        f"    if time.time() - t0 > {timeout_s}: sys.exit(1)\n"
        "    time.sleep(0.5)\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code],
        timeout=timeout_s + 60,
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    if p.returncode != 0:
        raise RuntimeError(
            f"Ray cluster at {address}: fewer than {n} nodes alive after "
            f"{timeout_s:g} s:\n{p.stderr[-3000:]}"
        )


class LocalCluster:
    """`with LocalCluster(workers=2, head_cpus=0) as c: run_sweep(..., address=c.address)`.
    The driver process gets the cluster's token in its environment while the cluster is up
    (start the cluster before this process first imports ray, or export RAY_AUTH_MODE=token
    and RAY_AUTH_TOKEN yourself: Ray reads them at import)."""

    def __init__(self, workers: int = 1, head_cpus: int = 0, worker_cpus: int = 1):
        self.workers, self.head_cpus, self.worker_cpus = workers, head_cpus, worker_cpus
        self.procs: list[subprocess.Popen] = []
        self.tmp: Path | None = None
        self.address = ""
        self._old: dict[str, str | None] = {}

    def start(self) -> LocalCluster:
        self.tmp = Path(tempfile.mkdtemp(prefix="rt", dir="/tmp"))  # short socket paths
        env = {
            **os.environ,
            "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN": _TOKEN,
            "RAY_USAGE_STATS_ENABLED": "0",
        }
        self._old = {k: os.environ.get(k) for k in AUTH_KEYS}
        os.environ.update({k: env[k] for k in AUTH_KEYS})
        port = free_port()
        self.address = f"127.0.0.1:{port}"
        common = ["--node-ip-address", "127.0.0.1", "--block", "--disable-usage-stats"]
        try:
            self._spawn(
                [
                    _ray(),
                    "start",
                    "--head",
                    "--port",
                    str(port),
                    "--num-cpus",
                    str(self.head_cpus),
                    "--include-dashboard=false",
                    "--temp-dir",
                    str(self.tmp),
                    *common,
                ],
                env,
                "head",
            )
            wait_nodes(self.address, 1, env)
            for i in range(self.workers):
                self._spawn(
                    [
                        _ray(),
                        "start",
                        "--address",
                        self.address,
                        "--num-cpus",
                        str(self.worker_cpus),
                        *common,
                    ],
                    env,
                    f"worker{i}",
                )
            wait_nodes(self.address, 1 + self.workers, env)
        except BaseException:
            self.stop()
            raise
        return self

    def _spawn(self, cmd: list[str], env: dict, name: str) -> None:
        assert self.tmp is not None
        with open(self.tmp / f"{name}.log", "w") as log:
            self.procs.append(
                subprocess.Popen(
                    cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
                )
            )

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(self.procs):
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self.procs = []
        for k, v in self._old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        self._old = {}
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.tmp = None

    def __enter__(self) -> LocalCluster:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
