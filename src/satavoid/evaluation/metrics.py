"""reports/metrics.json from per-episode rows (docs/contracts.md, DESIGN "Evaluation contract").

success_rate is the paper's Table 1 sense: the share of episodes WITHOUT a collision
(success + fuel_depleted + timeout); the four outcomes are counted in `terminations`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from satavoid.env.reward import COMPONENTS

TERMINATIONS = ("success", "collision", "fuel_depleted", "timeout")
CONTROLLER_ORDER = ("ppo", "dqn", "rule_based", "impulsive", "no_action", "optimal")


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95% Wilson score interval for a binomial proportion."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def _r(x: float) -> float:
    """Round for a stable JSON text (12 significant digits)."""
    x = float(x)
    if not math.isfinite(x):
        return x
    return float(f"{x:.12g}")


def controller_metrics(df: pd.DataFrame) -> dict:
    n = len(df)
    outcomes = df["outcome"].value_counts()
    term = {k: int(outcomes.get(k, 0)) for k in TERMINATIONS}
    collisions = term["collision"]
    ok = n - collisions
    lo, hi = wilson_interval(ok, n)
    comps = {c: _r(df[f"r_{c}"].mean()) for c in COMPONENTS}
    comps["total"] = _r(df["reward"].mean())
    succ = df[df["success"]]
    bound = df["dv_bound_mps"].to_numpy(float) if "dv_bound_mps" in df else np.full(n, np.nan)
    eff = np.nan
    if len(succ) and "dv_bound_mps" in df:
        b = succ["dv_bound_mps"].to_numpy(float)
        dv = succ["delta_v_mps"].to_numpy(float)
        # bound / dv, with 0/0 (nothing needed, nothing spent) counted as perfect
        ratio = np.where(dv > 0, b / np.where(dv > 0, dv, 1.0), np.where(b > 0, 0.0, 1.0))
        eff = float(np.nanmean(ratio))
    return {
        "episodes": n,
        "success_rate": _r(ok / n) if n else 0.0,
        "success_rate_ci95": [_r(lo), _r(hi)],
        "collision_rate": _r(collisions / n) if n else 0.0,
        "collisions": collisions,
        "terminations": term,
        "avg_reward": _r(df["reward"].mean()),
        "avg_steps": _r(df["steps"].mean()),
        "avg_delta_v_mps": _r(df["delta_v_mps"].mean()),
        "avg_min_distance_m": _r(df["min_distance_m"].mean()),
        "fuel_used_kg": _r(df["fuel_used_kg"].mean()),
        "reward_components": comps,
        "dv_bound_mps_mean": _r(np.nanmean(bound)) if np.isfinite(bound).any() else None,
        "dv_efficiency": _r(eff) if math.isfinite(eff) else None,
    }


def metrics_from_episodes(episodes: pd.DataFrame) -> dict:
    out = {}
    keys = [k for k in CONTROLLER_ORDER if k in set(episodes["controller"])]
    keys += sorted(set(episodes["controller"]) - set(keys))
    for key in keys:
        out[key] = controller_metrics(episodes[episodes["controller"] == key])
    return out


def write_metrics(metrics: dict, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(metrics, indent=2, sort_keys=False) + "\n")
    tmp.replace(path)
