"""The operational burn solver (`burns.min_norm_burn`) against its previous implementation.

The solver finds, per conjunction, the least delta-v burn that brings the CDM's Pc to a
target: ~3,000 ray-exit Pc evaluations per CDM. Until commit 7d385d4 each bisection step
was one vectorised `pc_foster` call (input checks and a numba launch per step); now the
doubling and bisection of every ray run in one numba kernel (`burns._exit_row`, rows in
parallel). The algorithm is unchanged, so the burns must be bit-identical: this script
asserts it on every workload before it reports a time.

Reference: `src/satavoid/operational/burns.py` of commit 7d385d4, loaded from git (run in
a checkout). Workload: single-threat CDMs above 1e-4 of generated operational events (the
decision env fires on a few of its 32 envs per step; the evaluation on chunks of 1,000),
target 1e-5. Median of --repeats runs, both implementations side by side in one process.

    python benchmarks/burn_solver.py [--repeats 5] [--threads N]
-> benchmarks/results/burn_solver.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REFERENCE_COMMIT = "7d385d4"
ROOT = Path(__file__).resolve().parents[1]


def reference_module():
    src = subprocess.run(["git", "show", f"{REFERENCE_COMMIT}:src/satavoid/operational/burns.py"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "burns_reference.py"
        path.write_text(src)
        spec = importlib.util.spec_from_file_location("burns_reference", path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    return mod


def median_time(fn, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/burn_solver.json"))
    args = ap.parse_args()

    import numba

    from satavoid.config import Params
    from satavoid.fileio import atomic_write_text
    from satavoid.operational import burns
    from satavoid.operational import scenario as S

    if args.threads:
        numba.set_num_threads(args.threads)
    cfg = Params().operational
    ev = S.generate(cfg, np.arange(3000))
    k = 6
    rows_all = np.flatnonzero(ev.pc[:, k] > 1e-4)
    ref = reference_module()
    results = []
    for batch in (4, 32, min(256, len(rows_all))):
        rows = rows_all[:batch]
        a = (ev.r_rel[rows, 0, k], ev.v_rel[rows, 0], ev.stm_rv[rows, k])
        kw = dict(cov_m2=ev.cov[rows, 0, k], hbr_m=cfg.hbr_m, pc_target=1e-5)
        burns.min_norm_burn(*a, **kw)  # compile outside the timing
        ref.min_norm_burn(*a, **kw)
        reps = args.repeats if batch < 100 else max(1, args.repeats // 2)
        t_new, b_new = median_time(lambda a=a, kw=kw: burns.min_norm_burn(*a, **kw), reps)
        t_ref, b_ref = median_time(lambda a=a, kw=kw: ref.min_norm_burn(*a, **kw), reps)
        if not (np.array_equal(b_new.dv_mps, b_ref.dv_mps)
                and np.array_equal(b_new.dmu_m, b_ref.dmu_m)):
            sys.exit(f"burn_solver: the burns of batch {batch} differ from {REFERENCE_COMMIT}'s")
        results.append({"cdms": int(batch), "repeats": reps, "reference_s": t_ref,
                        "kernel_s": t_new, "speedup": t_ref / t_new, "identical": True})
        print(f"{batch:4d} CDMs: reference {t_ref * 1e3:8.1f} ms, kernel {t_new * 1e3:8.1f} ms, "
              f"{t_ref / t_new:5.2f}x, burns bit-identical")
    doc = {"benchmark": "burn_solver", "reference_commit": REFERENCE_COMMIT,
           "numba_threads": numba.get_num_threads(),
           "machine": {"cpu": platform.processor() or platform.machine(),
                       "cores": os.cpu_count(), "python": platform.python_version(),
                       "numba": numba.__version__, "numpy": np.__version__},
           "results": results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(args.out), json.dumps(doc, indent=2) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
