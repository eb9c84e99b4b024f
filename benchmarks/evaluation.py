"""Evaluation speed: the three classical controllers on the 1,000-episode eval split,
with per-step telemetry written to Parquet (goal: under 2 minutes on 2 cores).

    .venv/bin/python benchmarks/evaluation.py [--episodes N]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from propagation import machine  # noqa: E402

from satavoid.config import load_params  # noqa: E402
from satavoid.controllers import make_controller  # noqa: E402
from satavoid.evaluation.runner import run_controller  # noqa: E402
from satavoid.evaluation.telemetry import TelemetryWriter  # noqa: E402
from satavoid.scenario.generator import ScenarioGenerator  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "evaluation.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=None)
    args = ap.parse_args(argv)
    params = load_params()
    bps = ScenarioGenerator(params).build_split("eval", args.episodes)
    res = {"machine": machine(), "episodes": len(bps), "controllers": {}}
    total = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("rule_based", "impulsive", "no_action"):
            ctrl = make_controller(name, params)
            w = TelemetryWriter(tmp, name, params.evaluation.row_group_rows)
            t0 = time.perf_counter()
            df = run_controller(params, ctrl, bps, batch_size=params.evaluation.batch_size,
                                telemetry=w)
            w.close()
            secs = time.perf_counter() - t0
            total += secs
            res["controllers"][name] = {"seconds": secs, "episodes_per_s": len(bps) / secs,
                                        "telemetry_rows": w.rows_written,
                                        "success_rate": float(df["success"].mean())}
            print(f"{name:>10}: {secs:6.1f} s, {len(bps) / secs:6.1f} episodes/s, "
                  f"{w.rows_written} telemetry rows")
    res["total_seconds"] = total
    print(f"total {total:.1f} s for 3 x {len(bps)} episodes (goal < 120 s)")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
