"""Wall time of the classical controllers on the operational profile (target: 10,000
events in under 5 minutes). Usage: python benchmarks/operational_eval.py [events]"""

from __future__ import annotations

import sys
import time

from satavoid.config import load_params
from satavoid.operational.evaluate import evaluate, markdown_table, metrics

if __name__ == "__main__":
    cfg = load_params().operational
    n = int(sys.argv[1]) if len(sys.argv) > 1 else cfg.events
    t0 = time.perf_counter()
    rec = evaluate(cfg, n)
    m = metrics(rec, cfg, cfg.seed)
    dt = time.perf_counter() - t0
    print(markdown_table(m))
    print(f"operational_eval: {n} events, 4 classical controllers: {dt:.1f} s "
          f"({'PASS' if dt < 300 or n < 10000 else 'FAIL'} < 300 s for 10,000)")
