"""reports/metrics.json from per-episode rows (docs/contracts.md, DESIGN "Evaluation contract").

success_rate is the paper's Table 1 sense: the share of episodes WITHOUT a collision
(success + fuel_depleted + timeout); the four outcomes are counted in `terminations`.
mission_success_rate is the operator's: the share of episodes whose outcome is `success` (no
collision, inside env.station_keeping_tolerance_m at the end, fuel left), with its Wilson
interval; it leads the report.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from satavoid.env.reward import COMPONENTS
from satavoid.fileio import atomic_write_text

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


def _r(x: float) -> float | None:
    """Round for a stable JSON text (12 significant digits); NaN and infinities (a mean over
    no episode, an episode with no object) become null: they are not JSON."""
    x = float(x)
    if not math.isfinite(x):
        return None
    return float(f"{x:.12g}")


def controller_metrics(df: pd.DataFrame) -> dict:
    n = len(df)
    outcomes = df["outcome"].value_counts()
    term = {k: int(outcomes.get(k, 0)) for k in TERMINATIONS}
    collisions = term["collision"]
    ok = n - collisions
    lo, hi = wilson_interval(ok, n)
    # what an operator calls success: no collision, inside the station-keeping tolerance at
    # the end, fuel left: the outcome `success` (timeouts drifted out, fuel_depleted ran dry)
    mission = term["success"]
    m_lo, m_hi = wilson_interval(mission, n)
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
        "mission_success_rate": _r(mission / n) if n else 0.0,
        "mission_success_rate_ci95": [_r(m_lo), _r(m_hi)],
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
        **_risk_metrics(df),
    }


def _risk_metrics(df: pd.DataFrame) -> dict:
    """Collision probability (satavoid.evaluation.risk_eval): the no-action Pc of the planned
    threats at the first decision (pc_initial), the Pc of the flown trajectory (pc_final),
    and the summed residual risk (expected collisions by Pc)."""
    out: dict = {}
    for col in ("pc_initial", "pc_final"):
        x = df[col].to_numpy(float) if col in df else np.full(len(df), np.nan)
        ok = np.isfinite(x)
        out[f"{col}_mean"] = _r(x[ok].mean()) if ok.any() else None
        out[f"{col}_max"] = _r(x[ok].max()) if ok.any() else None
    x = df["pc_final"].to_numpy(float) if "pc_final" in df else np.full(len(df), np.nan)
    out["residual_risk_sum"] = _r(x[np.isfinite(x)].sum()) if np.isfinite(x).any() else None
    return out


def metrics_from_episodes(episodes: pd.DataFrame) -> dict:
    out = {}
    keys = [k for k in CONTROLLER_ORDER if k in set(episodes["controller"])]
    keys += sorted(set(episodes["controller"]) - set(keys))
    for key in keys:
        out[key] = controller_metrics(episodes[episodes["controller"] == key])
    return out


def write_metrics(metrics: dict, path: str | Path) -> None:
    """metrics.json, atomically; a NaN or infinity anywhere is an error (not JSON)."""
    atomic_write_text(path, json.dumps(metrics, indent=2, sort_keys=False, allow_nan=False)
                      + "\n")


# the headline set per controller: what `dvc metrics show / diff` and `dvc exp show` display
HEADLINE_KEYS = ("mission_success_rate", "success_rate", "collisions", "avg_delta_v_mps",
                 "dv_efficiency", "pc_final_mean")


def headline_metrics(metrics: dict, profile: str) -> dict:
    """{profile: {controller: {headline key: value}}} (reports/headline.json): a compact view
    of metrics.json, keyed by profile so a diff never compares one profile with another."""
    return {profile: {ctrl: {k: m.get(k) for k in HEADLINE_KEYS} for ctrl, m in metrics.items()}}

