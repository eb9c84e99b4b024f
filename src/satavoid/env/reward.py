"""The paper's reward (Algorithm 2), batched over episodes.

Per step, with d_coll = r_eff and d_safe = d_coll + B (B = reward.safety_buffer_m):
  collision: -P_coll (and the episode ends); otherwise the sum of
  survival            + c_surv
  distance            + c_d min(d_t - d_safe, 8000) + coast bonus (dv < 0.005)  if d_t > d_safe
                      - 0.00015 min(d_safe - d_t, 8000)                          otherwise
  projected_miss      + lambda_proj min(max(d_pm - d_coll, 0), 15000)
  closing             + 0.5 max(0, (v_prev - v) / max(v_prev, 1e-6)), only while v_prev > 0
  delta_v_penalty     - (c1 dv + c2 dv^2) (0.6 if d_t <= d_safe else 1)
                      - 1[dv > 0.2] p_large (dv - 0.2)^2 - 1[dv < 0.25] lambda_smooth |da|^2
  cumulative_penalty  - c_sum [phi(sum dv after the step) - phi(sum dv before it)],
                      phi(x) = max(x - v_soft, 0)^1.3
  milestone           + R_mile every 100 steps
Resolutions (not in the paper):
- d_pm, the projected miss distance, is that of the top threat (reward.projected_miss_of:
  "threat"): the approaching object (closest approach within env.threat_horizon_s) with
  the smallest projected miss, the object `relative` observation slot 0 describes; when
  nothing approaches, the term is at its cap. The paper does not say whose miss it is;
  measured with the nearest object's ("nearest"), the term pays up to 3.0 per step (train
  coefficients) for keeping the nearest object 15 km away, i.e. for leaving the nominal
  slot, whose neighbourhood the background objects crowd, long after the encounter: PPO
  then thrusts on all 1,000 steps (334 m/s per episode).
- the closing term is applied only while the object was approaching (v_prev > 0); for a
  receding object the paper's formula divides by 1e-6.
- the cumulative penalty is charged as the increment of c_sum (sum dv - v_soft)^1.3, so an
  episode pays c_sum (total dv - v_soft)^1.3 in all. Charged in full at every step while the
  budget is exceeded (the paper's literal reading), it makes every later step cost more than
  a collision: learners then end episodes on purpose (dumping fuel or colliding). Measured:
  a PPO run with the literal reading burned all 300 kg of fuel (1,049 m/s) in every
  training episode.
"""

from __future__ import annotations

import numpy as np

from satavoid.config import RewardCoefficients, RewardConfig

COMPONENTS = (
    "survival",
    "distance",
    "closing",
    "milestone",
    "delta_v_penalty",
    "cumulative_penalty",
    "projected_miss",
    "collision",
)


def compute_reward(
    rc: RewardConfig,
    coef: RewardCoefficients,
    *,
    collided: np.ndarray,
    d_t: np.ndarray,
    d_coll: np.ndarray,
    dv: np.ndarray,
    dv_cum: np.ndarray,
    d_pm: np.ndarray,
    v_close: np.ndarray,
    v_close_prev: np.ndarray,
    da2: np.ndarray,
    step: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Returns (total (B,), {component: (B,)}); the components add up to the total."""
    ok = ~collided
    d_safe = d_coll + rc.safety_buffer_m
    far = d_t > d_safe
    d_t_f = np.where(np.isfinite(d_t), d_t, 1e30)
    distance = np.where(
        far,
        coef.distance * np.minimum(d_t_f - d_safe, rc.distance_cap_m)
        + np.where(dv < rc.coast_threshold_mps, coef.coast_bonus, 0.0),
        -rc.proximity_penalty * np.minimum(d_safe - d_t_f, rc.distance_cap_m),
    )
    d_pm_f = np.where(np.isfinite(d_pm), d_pm, 1e30)
    projected = coef.projected_miss * np.minimum(np.maximum(d_pm_f - d_coll, 0.0),
                                                 rc.projected_cap_m)
    approaching = v_close_prev > 0
    closing = np.where(
        approaching,
        rc.closing_weight
        * np.maximum(0.0, (v_close_prev - v_close) / np.maximum(v_close_prev, 1e-6)),
        0.0,
    )
    dv_cost = (coef.dv_linear * dv + coef.dv_quadratic * dv**2) * np.where(
        far, 1.0, rc.near_dv_scale
    )
    over = dv - rc.large_burn_threshold_mps
    dv_cost = dv_cost + np.where(over > 0, coef.large_burn * over**2, 0.0)
    dv_cost = dv_cost + np.where(dv < rc.smooth_threshold_mps, coef.smoothness * da2, 0.0)
    def phi(x):
        return np.maximum(x - rc.soft_dv_budget_mps, 0.0) ** rc.cumulative_exponent

    cumulative = -coef.cumulative * (phi(dv_cum) - phi(dv_cum - dv))
    milestone = np.where(step % rc.milestone_every == 0, coef.milestone, 0.0)
    comps = {
        "survival": np.where(ok, coef.survival, 0.0),
        "distance": np.where(ok, distance, 0.0),
        "closing": np.where(ok, closing, 0.0),
        "milestone": np.where(ok, milestone, 0.0),
        "delta_v_penalty": np.where(ok, -dv_cost, 0.0),
        "cumulative_penalty": np.where(ok, cumulative, 0.0),
        "projected_miss": np.where(ok, projected, 0.0),
        "collision": np.where(collided, -coef.collision_penalty, 0.0),
    }
    total = np.zeros_like(d_t, dtype=float)
    for name in COMPONENTS:
        total = total + comps[name]
    return total, comps
