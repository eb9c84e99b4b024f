"""Sweep throughput on Ray: trials/hour with 1 and 2 worker nodes, and the per-trial cost of
Ray + tracking against plain in-process runs of the same trials.

Workload: --trials tiny PPO trials (one setting, seeds 0..N-1; the test suite's tiny params:
--steps PPO steps, 8 eval episodes, PPO + rule_based evaluated).
  plain   the N trials one after the other in one fresh Python process
          (satavoid.sweep.trial.run_trial, no tracking): imports and numba compilation once.
  ray-1   the same trials (another sweep name: other ids, same params) through
          `run_sweep(address=...)` on a local cluster: a head with 0 CPUs and a worker node
          with 1 CPU (1 Ray worker at a time), logging to MLflow (a PostgreSQL-backed
          `mlflow server` started here when PostgreSQL is installed, else a sqlite store).
  ray-2   the same with a worker node of 2 CPUs: 2 Ray workers run trials side by side.
          (Two worker nodes on one machine's 127.0.0.1 did not both register with Ray
          2.60 here; on separate machines each node adds its CPUs the same way.)
overhead_per_trial_s = (wall(ray-1) - wall(plain)) / N: cluster connection, task dispatch,
the worker's own imports and compilation, the MLflow child run (params, metrics, model
artifact) and the records. scaling_efficiency = wall(ray-1) / (2 * wall(ray-2)).
The machine's core count bounds what 2 workers can do (the driver, the MLflow server and
PostgreSQL share the cores).

    python benchmarks/sweep_scaling.py [--trials 4] [--steps 1024] [--out FILE]
-> benchmarks/results/sweep_scaling.json (default)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def base_params(steps: int) -> dict:
    return {
        "profile": "smoke",
        "tle": {"offline": True},
        "scenario": {
            "n_debris": [2, 4],
            "max_debris": 4,
            "train": {"seed": 1001, "episodes": 8},
            "validation": {"seed": 2002, "episodes": 4},
            "eval": {"seed": 3003, "episodes": 8},
        },
        "env": {"max_steps": 60, "obs_debris": 4, "relative_slots": None},
        "training": {
            "eval_every_steps": steps // 2,
            "validation_episodes": 2,
            "checkpoint_every_steps": steps,
            "curriculum": [
                {
                    "name": "basic",
                    "steps": steps,
                    "collision_probability": 1.0,
                    "debris_radius_m": 100.0,
                }
            ],
            "ppo": {
                "total_timesteps": steps,
                "n_envs": 2,
                "n_steps": 64,
                "batch_size": 32,
                "n_epochs": 1,
                "net_arch": [16, 16],
            },
        },
        "evaluation": {"batch_size": 8},
    }


def write_sweep(folder: Path, name: str, trials: int) -> Path:
    doc = {
        "name": name,
        "base_params": "base.yaml",
        "seeds": list(range(trials)),
        "controllers": ["ppo", "rule_based"],
        "bootstrap_reps": 200,
        "max_retries": 0,
        "out_dir": str(folder / name / "out"),
        "report_dir": str(folder / name / "report"),
    }
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


PLAIN = """
import json, sys, time
from satavoid.sweep.runner import _payload
from satavoid.sweep.spec import load_sweep
from satavoid.sweep.trial import run_trial
spec = load_sweep(sys.argv[1])
t0 = time.perf_counter()
walls = []
for t in spec.trials:
    t1 = time.perf_counter()
    run_trial(_payload(spec, t, None, "bench"))
    walls.append(time.perf_counter() - t1)
print(json.dumps({"wall_s": time.perf_counter() - t0, "trial_s": walls}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--steps", type=int, default=1024, help="PPO steps per trial")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "sweep_scaling.json"))
    args = ap.parse_args()
    from satavoid.sweep import server
    from satavoid.sweep.localcluster import LocalCluster
    from satavoid.sweep.runner import run_sweep
    from satavoid.sweep.spec import load_sweep

    work = Path(tempfile.mkdtemp(prefix="swbench", dir="/tmp"))
    os.chmod(work, 0o755)
    (work / "base.yaml").write_text(yaml.safe_dump(base_params(args.steps)))
    out: dict = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "trials": args.trials,
        "ppo_steps": args.steps,
    }
    state = None
    try:
        try:
            state = server.start(work / "tracking")
            uri, out["tracking"] = state["uri"], "mlflow server + PostgreSQL"
        except server.ServerError as exc:
            uri, out["tracking"] = f"sqlite:///{work / 'mlflow.db'}", f"sqlite ({exc})"
        print(f"tracking: {out['tracking']} at {uri}", flush=True)

        p = subprocess.run(
            [sys.executable, "-c", PLAIN, str(write_sweep(work, "plain", args.trials))],
            capture_output=True,
            text=True,
            check=True,
        )
        plain = json.loads(p.stdout.strip().splitlines()[-1])
        out["plain"] = plain
        print(f"plain: {plain['wall_s']:.1f} s for {args.trials} trials", flush=True)

        for workers in (1, 2):
            spec = load_sweep(write_sweep(work, f"ray{workers}", args.trials))
            t_up = time.perf_counter()
            with LocalCluster(workers=1, head_cpus=0, worker_cpus=workers) as cluster:
                up = time.perf_counter() - t_up
                t0 = time.perf_counter()
                res = run_sweep(
                    spec, address=cluster.address, tracking_uri=uri, progress=False, summarize=False
                )
                wall = time.perf_counter() - t0
            assert len(res.done) == args.trials and not res.failed, res
            out[f"ray{workers}"] = {
                "wall_s": wall,
                "cluster_start_s": up,
                "trials_per_hour": args.trials * 3600 / wall,
            }
            print(
                f"ray, {workers} worker(s): {wall:.1f} s, {args.trials * 3600 / wall:.0f} trials/h",
                flush=True,
            )
    finally:
        if state is not None:
            server.stop(work / "tracking")
        shutil.rmtree(work, ignore_errors=True)

    n = args.trials
    out["plain"]["trials_per_hour"] = n * 3600 / out["plain"]["wall_s"]
    out["overhead_per_trial_s"] = (out["ray1"]["wall_s"] - out["plain"]["wall_s"]) / n
    out["overhead_fraction"] = out["ray1"]["wall_s"] / out["plain"]["wall_s"] - 1
    out["speedup_2_workers"] = out["ray1"]["wall_s"] / out["ray2"]["wall_s"]
    out["scaling_efficiency"] = out["speedup_2_workers"] / 2
    print(f"\n{'run':<10}{'wall s':>9}{'trials/h':>10}")
    for k in ("plain", "ray1", "ray2"):
        print(f"{k:<10}{out[k]['wall_s']:>9.1f}{out[k]['trials_per_hour']:>10.0f}")
    print(
        f"overhead of Ray + tracking per trial: {out['overhead_per_trial_s']:.2f} s "
        f"({100 * out['overhead_fraction']:.0f} %); 2 workers: speedup "
        f"{out['speedup_2_workers']:.2f}, scaling efficiency "
        f"{100 * out['scaling_efficiency']:.0f} %"
    )
    from satavoid.fileio import atomic_write_json

    atomic_write_json(args.out, out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
