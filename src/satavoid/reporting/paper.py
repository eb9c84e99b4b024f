"""The paper's published numbers (1,000-run evaluation), for the comparison table.

Source: "Satellite Trajectory Optimization via Proximal Policy Optimization for Space Debris
Avoidance" (IEEE Access, 2026), Tables "Agent Performance", "Termination counts" and "Mean
reward components per episode" (summarised in shared/paper-summary.md). Keys and units
follow reports/metrics.json: rates are fractions, delta-v in m/s, distances in m, fuel in kg.
The paper's "success rate" is 1 - collision rate (episodes without a collision), the same
sense as our `success_rate`. The paper has no min-delta-v (`optimal`) baseline.
"""

from __future__ import annotations

from typing import Any

PAPER_EPISODES = 1000

# Table "Agent Performance (1,000-run evaluation)".
PAPER_PERFORMANCE: dict[str, dict[str, float]] = {
    "ppo": {
        "collision_rate": 0.025,
        "collisions": 25,
        "success_rate": 0.975,
        "avg_reward": 3.47e7,
        "avg_steps": 976.20,
        "avg_delta_v_mps": 888.410,
        "avg_min_distance_m": 1428.59,
        "fuel_used_kg": 254.492,
    },
    "dqn": {
        "collision_rate": 0.620,
        "collisions": 620,
        "success_rate": 0.380,
        "avg_reward": -4.74e4,
        "avg_steps": 319.68,
        "avg_delta_v_mps": 147.748,
        "avg_min_distance_m": 176055.46,
        "fuel_used_kg": 45.915,
    },
    "rule_based": {
        "collision_rate": 0.793,
        "collisions": 793,
        "success_rate": 0.207,
        "avg_reward": 7.35e6,
        "avg_steps": 276.89,
        "avg_delta_v_mps": 437.606,
        "avg_min_distance_m": 235.01,
        "fuel_used_kg": 137.666,
    },
    "impulsive": {
        "collision_rate": 0.725,
        "collisions": 725,
        "success_rate": 0.275,
        "avg_reward": 1.00e7,
        "avg_steps": 321.13,
        "avg_delta_v_mps": 12.175,
        "avg_min_distance_m": 269.54,
        "fuel_used_kg": 4.125,
    },
    "no_action": {
        "collision_rate": 1.000,
        "collisions": 1000,
        "success_rate": 0.000,
        "avg_reward": 3.87e5,
        "avg_steps": 63.96,
        "avg_delta_v_mps": 0.000,
        "avg_min_distance_m": 140.11,
        "fuel_used_kg": 0.000,
    },
}

# Table "Termination counts (1,000-run evaluation)".
PAPER_TERMINATIONS: dict[str, dict[str, int]] = {
    "ppo": {"success": 970, "collision": 25, "fuel_depleted": 5, "timeout": 0},
    "dqn": {"success": 200, "collision": 620, "fuel_depleted": 0, "timeout": 180},
    "rule_based": {"success": 207, "collision": 793, "fuel_depleted": 0, "timeout": 0},
    "impulsive": {"success": 275, "collision": 725, "fuel_depleted": 0, "timeout": 0},
    "no_action": {"success": 0, "collision": 1000, "fuel_depleted": 0, "timeout": 0},
}

# Table "Mean reward components per episode" (the paper gives no projected-miss or
# collision column; its totals include them).
PAPER_REWARD_COMPONENTS: dict[str, dict[str, float]] = {
    "ppo": {"survival": 1.95e3, "distance": 3.48e7, "closing": 5.21, "milestone": 9.74e1,
            "delta_v_penalty": -8.05e2, "cumulative_penalty": -5.32e4, "total": 3.47e7},
    "dqn": {"survival": 6.38, "distance": 9.86e2, "closing": 0.31, "milestone": 1.12,
            "delta_v_penalty": -1.74e3, "cumulative_penalty": -4.60e4, "total": -4.74e4},
    "rule_based": {"survival": 5.52e2, "distance": 7.37e6, "closing": 1.19, "milestone": 2.18e1,
                   "delta_v_penalty": -1.25e3, "cumulative_penalty": -1.33e4,
                   "total": 7.35e6},
    "impulsive": {"survival": 6.41e2, "distance": 1.00e7, "closing": 0.61, "milestone": 2.75e1,
                  "delta_v_penalty": -5.95, "cumulative_penalty": 0.0, "total": 1.00e7},
    "no_action": {"survival": 1.26e2, "distance": 3.87e5, "closing": 0.0, "milestone": 0.0,
                  "delta_v_penalty": 0.0, "cumulative_penalty": 0.0, "total": 3.87e5},
}

# Metrics compared in the paper_comparison table: (key, label, unit, kind).
# kind "rate" is a fraction shown in percent (difference in percentage points).
COMPARED_METRICS: tuple[tuple[str, str, str, str], ...] = (
    ("collision_rate", "Collision rate", "%", "rate"),
    ("success_rate", "Success rate (no collision)", "%", "rate"),
    ("avg_reward", "Avg reward", "", "reward"),
    ("avg_steps", "Avg steps", "", "number"),
    ("avg_delta_v_mps", "Avg delta-v", "m/s", "number"),
    ("avg_min_distance_m", "Avg min distance", "m", "number"),
    ("fuel_used_kg", "Fuel used", "kg", "number"),
    ("terminations.success", "Terminations: success", "episodes", "count"),
    ("terminations.collision", "Terminations: collision", "episodes", "count"),
    ("terminations.fuel_depleted", "Terminations: fuel depleted", "episodes", "count"),
    ("terminations.timeout", "Terminations: timeout", "episodes", "count"),
)


def paper_value(controller: str, metric: str) -> float | None:
    """The paper's number for `controller` and `metric` (dotted for terminations)."""
    if metric.startswith("terminations."):
        t = PAPER_TERMINATIONS.get(controller)
        return None if t is None else float(t[metric.split(".", 1)[1]])
    p = PAPER_PERFORMANCE.get(controller)
    if p is None or metric not in p:
        return None
    return float(p[metric])


def paper_controllers() -> tuple[str, ...]:
    return tuple(PAPER_PERFORMANCE)


def as_dict() -> dict[str, Any]:
    """Everything above as one JSON-able dict (for provenance in the report)."""
    return {
        "episodes": PAPER_EPISODES,
        "performance": PAPER_PERFORMANCE,
        "terminations": PAPER_TERMINATIONS,
        "reward_components": PAPER_REWARD_COMPONENTS,
    }
