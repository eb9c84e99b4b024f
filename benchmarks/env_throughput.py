"""Environment throughput: batched core and gym env vs the paper-style reference.

Measures control steps per second of the batched core at B = 1, 8 and 1,000 episodes with
100 debris each (RK4, 10 s control interval, J2 + Sun + Moon, collision check inside every
step, reward and observation), and of the gym env under random actions. Side by side in the
same run, the paper-style reference of benchmarks/propagation.py (semi-implicit Euler at
1 s, three astropy ephemeris calls per step, a Python loop over the debris) is timed on the
same 101 bodies. Everything is compared per simulated second. Medians over repeats.

    .venv/bin/python benchmarks/env_throughput.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from propagation import machine, run_reference, scenario  # noqa: E402

from satavoid.config import Params, parse_params  # noqa: E402
from satavoid.env.core import BatchedCore  # noqa: E402
from satavoid.env.gym_env import SatAvoidEnv  # noqa: E402
from satavoid.env.observation import observe  # noqa: E402
from satavoid.scenario.generator import ScenarioGenerator  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "env_throughput.json"


def bench_params() -> Params:
    d = Params().model_dump(mode="json")
    d["scenario"]["n_debris"] = [100, 100]
    d["env"]["max_steps"] = 1000
    return parse_params(d)


def time_core(params, bps, steps: int, repeats: int) -> float:
    """Median control steps per second of one BatchedCore over len(bps) episodes."""
    B = len(bps)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(repeats):
        core = BatchedCore(params, B, "train", capacity=100)
        core.load(np.arange(B), bps)
        acts = rng.uniform(-0.05, 0.05, (steps, B, 3))
        t0 = time.perf_counter()
        for k in range(steps):
            core.step(acts[k])
            observe(core)
        rates.append(steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def time_gym(params, steps: int, repeats: int) -> float:
    rates = []
    for rep in range(repeats):
        env = SatAvoidEnv(params)
        env.action_space.seed(rep)
        env.reset(seed=rep)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, te, tr, _ = env.step(env.action_space.sample())
            if te or tr:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    return statistics.median(rates)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    args = ap.parse_args(argv)
    rep = 2 if args.quick else 3
    params = bench_params()
    ctrl_s = params.physics.control_interval_s
    gen = ScenarioGenerator(params)
    pool = gen.build_split("eval", 100)
    results = {"machine": machine(), "debris": 100, "control_interval_s": ctrl_s, "core": {}}
    # warm-up (numba compile from cache)
    time_core(params, pool[:2], 3, 1)
    for B, steps in ((1, 300), (8, 300), (1000, 10 if args.quick else 20)):
        bps = [pool[i % len(pool)] for i in range(B)]
        sps = time_core(params, bps, steps, rep)
        results["core"][f"B={B}"] = {
            "control_steps_per_s": sps,
            "episode_steps_per_s": sps * B,
            "sim_s_per_wall_s": sps * B * ctrl_s,
        }
        print(f"core B={B:5d}: {sps:9.1f} control steps/s, {sps * B:10.0f} episode-steps/s, "
              f"{sps * B * ctrl_s:12.0f} sim s / wall s")
    g = time_gym(params, 300 if args.quick else 1000, rep)
    results["gym_random_actions"] = {"steps_per_s": g, "sim_s_per_wall_s": g * ctrl_s}
    print(f"gym env (random actions): {g:9.1f} steps/s, {g * ctrl_s:10.0f} sim s / wall s")

    r0, v0 = scenario(100)
    span = 60.0 if args.quick else 120.0
    walls = [run_reference(r0, v0, span)[2] for _ in range(rep)]
    ref = span / statistics.median(walls)
    results["reference"] = {"sim_s_per_wall_s": ref, "span_s": span,
                            "design": "paper: semi-implicit Euler 1 s, 3 astropy calls/step, "
                                      "Python loop over debris"}
    print(f"paper-style reference: {ref:10.1f} sim s / wall s")
    ratios = {k: v["sim_s_per_wall_s"] / ref for k, v in results["core"].items()}
    ratios["gym"] = results["gym_random_actions"]["sim_s_per_wall_s"] / ref
    results["ratio_vs_reference"] = ratios
    for k, v in ratios.items():
        print(f"ratio {k:>7}: {v:10.0f}x  (goal >= 100x)")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
