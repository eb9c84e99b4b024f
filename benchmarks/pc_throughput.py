"""Throughput of the batched 2-D Pc (satavoid.risk.pc_foster) on one core.

Workload: B seeded random short-term encounters (relative position ~N(0, 200 m) per axis,
relative velocity ~N(0, 7 km/s), combined covariance A A^T (100 m)^2 + I, HBR uniform in
[5, 30] m), i.e. a mix of small and large Pc, aspect ratios and miss directions, plus a set
of hard cases (far misses near underflow, HBR >> sigma, aspect ratio 1e4). The timed call is
the public pc_foster (input checks included); the numba kernels are compiled (and cached)
before timing. Median over --repeats runs; prints evaluations per second.

Run: .venv/bin/python benchmarks/pc_throughput.py [--batch 100000] [--repeats 7] [--out f.json]
The target (issue 16) is >= 100,000 evaluations per second.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from satavoid.risk import pc_foster, pc_square  # noqa: E402

TARGET = 100_000


def workload(batch: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(batch, 3)) * 200.0
    v = rng.normal(size=(batch, 3)) * 7000.0
    A = rng.normal(size=(batch, 3, 3))
    C = A @ A.transpose(0, 2, 1) * 100.0**2 + np.eye(3)
    h = rng.uniform(5.0, 30.0, batch)
    return r, v, C, h


def hard_workload(batch: int, seed: int = 1):
    """Far misses (30-38 sigma), HBR 20-50x the minor sigma, aspect ratios up to 1e4."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 3, batch)
    r = np.zeros((batch, 3))
    v = np.zeros((batch, 3))
    v[:, 2] = 7e3
    C = np.zeros((batch, 3, 3))
    sig_minor = rng.uniform(5.0, 50.0, batch)
    aspect = np.where(k == 2, 10.0 ** rng.uniform(2, 4, batch), rng.uniform(1, 5, batch))
    ang = rng.uniform(0, np.pi, batch)
    c, s = np.cos(ang), np.sin(ang)
    smaj = sig_minor * aspect
    C[:, 0, 0] = (c * smaj) ** 2 + (s * sig_minor) ** 2
    C[:, 1, 1] = (s * smaj) ** 2 + (c * sig_minor) ** 2
    C[:, 0, 1] = C[:, 1, 0] = c * s * (smaj**2 - sig_minor**2)
    C[:, 2, 2] = 1.0
    far = rng.uniform(30, 38, batch) * sig_minor
    r[:, 0] = np.where(k == 0, far, rng.uniform(0, 3, batch) * sig_minor)
    h = np.where(k == 1, rng.uniform(20, 50, batch) * sig_minor, rng.uniform(2, 20, batch))
    return r, v, C, h


def rate(fn, args, batch: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return batch / statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=None, help="optional JSON output path")
    a = ap.parse_args(argv)
    typical = workload(a.batch)
    hard = hard_workload(a.batch // 10)
    pc_foster(*(x[:10] for x in typical))  # compile / load the numba cache
    pc_square(*(x[:10] for x in typical))
    res = {
        "pc_foster_typical_eval_per_s": rate(pc_foster, typical, a.batch, a.repeats),
        "pc_foster_hard_eval_per_s": rate(pc_foster, hard, a.batch // 10, a.repeats),
        "pc_square_eval_per_s": rate(pc_square, typical, a.batch, a.repeats),
        "pc_foster_single_call_us": 1e6
        / rate(pc_foster, [x[0] for x in typical], 1, max(a.repeats, 200)),
    }
    out = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "batch": a.batch,
        "repeats": a.repeats,
        "target_eval_per_s": TARGET,
        **res,
    }
    print(
        f"pc_foster, typical mix, batch {a.batch}: {res['pc_foster_typical_eval_per_s']:,.0f} "
        f"evaluations/s (target >= {TARGET:,})"
    )
    print(
        f"pc_foster, hard cases,  batch {a.batch // 10}: "
        f"{res['pc_foster_hard_eval_per_s']:,.0f} evaluations/s"
    )
    print(
        f"pc_square (closed form), batch {a.batch}: {res['pc_square_eval_per_s']:,.0f} "
        "evaluations/s"
    )
    print(f"pc_foster, one encounter per call: {res['pc_foster_single_call_us']:.1f} us/call")
    if a.out:
        a.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0 if res["pc_foster_typical_eval_per_s"] >= TARGET else 1


if __name__ == "__main__":
    raise SystemExit(main())
