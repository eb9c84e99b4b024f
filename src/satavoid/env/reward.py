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
from numba import njit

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


# numpy semantics where they differ from Python's min/max: on ties (signed zeros) numpy's
# maximum / minimum return the second operand
@njit(cache=True, inline="always")
def _np_max(a, b):
    return a if a > b else b


@njit(cache=True, inline="always")
def _np_min(a, b):
    return a if a < b else b


@njit(cache=True)
def _reward_kernel(collided, active, d_t, d_coll, dv, cumulative, d_pm, v_close, v_close_prev,
                   da2, step, k, out):
    """Per episode b, the components (rows: COMPONENTS order) and their total (last row),
    zero for episodes not running (active false). k: the scalar coefficients, in the order
    of `_coefficients`. Written as the numpy expressions it replaced were (the same
    operations in the same order, so the same bits: tested)."""
    (buffer, cap_d, coast_thr, c_d, coast_bonus, prox, c_proj, cap_proj, w_close, c1, c2,
     near_scale, large_thr, c_large, smooth_thr, c_smooth, every, c_mile, surv, p_coll) = k
    for b in range(d_t.shape[0]):
        for r in range(out.shape[0]):
            out[r, b] = 0.0
        if not active[b]:
            continue
        if collided[b]:
            out[7, b] = -p_coll
            out[8, b] = 0.0 + -p_coll  # the zero components summed before it
            continue
        d_safe = d_coll[b] + buffer
        far = d_t[b] > d_safe
        dtf = d_t[b] if np.isfinite(d_t[b]) else 1e30
        if far:
            distance = c_d * _np_min(dtf - d_safe, cap_d) + (coast_bonus if dv[b] < coast_thr
                                                             else 0.0)
        else:
            distance = -prox * _np_min(d_safe - dtf, cap_d)
        dpf = d_pm[b] if np.isfinite(d_pm[b]) else 1e30
        projected = c_proj * _np_min(_np_max(dpf - d_coll[b], 0.0), cap_proj)
        vp = v_close_prev[b]
        closing = (w_close * _np_max(0.0, (vp - v_close[b]) / _np_max(vp, 1e-6)) if vp > 0
                   else 0.0)
        x = dv[b]
        dv_cost = (c1 * x + c2 * (x * x)) * (1.0 if far else near_scale)
        over = x - large_thr
        dv_cost = dv_cost + (c_large * (over * over) if over > 0 else 0.0)
        dv_cost = dv_cost + (c_smooth * da2[b] if x < smooth_thr else 0.0)
        milestone = c_mile if step[b] % every == 0 else 0.0
        comps = (surv, distance, closing, milestone, -dv_cost, cumulative[b], projected, 0.0)
        total = 0.0
        for r in range(8):
            out[r, b] = comps[r]
            total = total + comps[r]
        out[8, b] = total


def _coefficients(rc: RewardConfig, coef: RewardCoefficients) -> tuple:
    return (rc.safety_buffer_m, rc.distance_cap_m, rc.coast_threshold_mps, coef.distance,
            coef.coast_bonus, rc.proximity_penalty, coef.projected_miss, rc.projected_cap_m,
            rc.closing_weight, coef.dv_linear, coef.dv_quadratic, rc.near_dv_scale,
            rc.large_burn_threshold_mps, coef.large_burn, rc.smooth_threshold_mps,
            coef.smoothness, int(rc.milestone_every), coef.milestone, coef.survival,
            coef.collision_penalty)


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
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Returns (total (B,), {component: (B,)}); the components add up to the total. Episodes
    with `active` false get zeros (default: all active)."""
    n = len(d_t)

    # the cumulative penalty's power stays in numpy (its SIMD pow differs from libm's in the
    # last bit, and the bits of every reward are part of what reproduces)
    def phi(x):
        return np.maximum(x - rc.soft_dv_budget_mps, 0.0) ** rc.cumulative_exponent

    cumulative = -coef.cumulative * (phi(dv_cum) - phi(dv_cum - dv))
    out = np.empty((len(COMPONENTS) + 1, n))
    f = np.float64
    _reward_kernel(np.asarray(collided, np.bool_),
                   np.ones(n, np.bool_) if active is None else np.asarray(active, np.bool_),
                   np.asarray(d_t, f), np.full(n, d_coll, f) if np.ndim(d_coll) == 0
                   else np.asarray(d_coll, f),
                   np.asarray(dv, f), np.asarray(cumulative, f),
                   np.asarray(d_pm, f), np.asarray(v_close, f), np.asarray(v_close_prev, f),
                   np.asarray(da2, f), np.asarray(step, np.int64), _coefficients(rc, coef), out)
    return out[-1], {name: out[i] for i, name in enumerate(COMPONENTS)}
