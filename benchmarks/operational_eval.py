"""Wall time of the classical controllers on the operational profile (target: 10,000
events in under 5 minutes with one threat per event).

Usage: python benchmarks/operational_eval.py [events] [min_threats max_threats]
(the threat range `operational.n_threats`, default the params')."""

from __future__ import annotations

import sys
import time

from satavoid.config import load_params
from satavoid.operational.evaluate import evaluate, markdown_table, metrics

if __name__ == "__main__":
    cfg = load_params().operational
    n = int(sys.argv[1]) if len(sys.argv) > 1 else cfg.events
    if len(sys.argv) > 3:
        cfg = cfg.model_validate(
            {**cfg.model_dump(), "n_threats": (int(sys.argv[2]), int(sys.argv[3]))}
        )
    t0 = time.perf_counter()
    rec = evaluate(cfg, n)
    m = metrics(rec, cfg, cfg.seed)
    dt = time.perf_counter() - t0
    print(markdown_table(m))
    lo, hi = cfg.n_threats
    print(
        f"operational_eval: {n} events, threats [{lo}, {hi}], 4 classical controllers: "
        f"{dt:.1f} s ({'PASS' if dt < 300 or n < 10000 or hi > 1 else 'FAIL'} < 300 s for "
        "10,000 with one threat)"
    )
