"""The reward kernel against the paper's Algorithm 2 written as plain numpy, bit for bit."""

import numpy as np
import pytest

from satavoid.env.reward import COMPONENTS, compute_reward
from tests.conftest import make_params
from tests.test_observation import assert_bits_equal


def _reference(rc, coef, *, collided, d_t, d_coll, dv, dv_cum, d_pm, v_close, v_close_prev,
               da2, step, active):
    """Algorithm 2 as whole-array numpy expressions (the form the kernel replaced)."""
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
    closing = np.where(v_close_prev > 0, rc.closing_weight * np.maximum(
        0.0, (v_close_prev - v_close) / np.maximum(v_close_prev, 1e-6)), 0.0)
    dv_cost = (coef.dv_linear * dv + coef.dv_quadratic * dv**2) * np.where(
        far, 1.0, rc.near_dv_scale)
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
    return np.where(active, total, 0.0), {k: np.where(active, c, 0.0) for k, c in comps.items()}


@pytest.mark.parametrize("reward_set", ["train", "eval"])
def test_reward_kernel_equals_algorithm_2_in_numpy(reward_set):
    p = make_params({})
    rc, coef = p.reward, getattr(p.reward, reward_set)
    rng = np.random.default_rng(8)
    n = 4000
    r_eff = rng.choice([35.0, 60.0, 110.0], n)
    kw = dict(
        collided=rng.random(n) < 0.05,
        d_t=np.where(rng.random(n) < 0.05, np.inf, 10 ** rng.uniform(0, 5, n)),
        d_coll=r_eff,
        # zero, deadband-small, smooth/large-burn thresholds straddled, full burns
        dv=np.where(rng.random(n) < 0.3, 0.0, 10 ** rng.uniform(-4, 0.3, n)),
        dv_cum=rng.uniform(0, 60, n),
        d_pm=np.where(rng.random(n) < 0.2, np.inf, np.where(rng.random(n) < 0.1, r_eff,
                                                             10 ** rng.uniform(0, 5, n))),
        v_close=rng.normal(0, 50, n),
        v_close_prev=np.where(rng.random(n) < 0.1, 0.0, rng.normal(0, 50, n)),
        da2=rng.uniform(0, 4, n),
        step=rng.integers(0, 1000, n),
        active=rng.random(n) < 0.9,
    )
    kw["dv_cum"] = kw["dv_cum"] + kw["dv"]  # the total after this step's burn
    kw["v_close"] = np.where(rng.random(n) < 0.1, kw["v_close_prev"], kw["v_close"])  # ties
    total, comps = compute_reward(rc, coef, **kw)
    ref_total, ref_comps = _reference(rc, coef, **kw)
    assert list(comps) == list(COMPONENTS)
    for name in COMPONENTS:
        assert_bits_equal(comps[name], ref_comps[name], name)
    assert_bits_equal(total, ref_total, "total")
    # every branch was exercised
    far = kw["d_t"] > r_eff + rc.safety_buffer_m
    assert far.any() and (~far).any() and (comps["closing"] > 0).any()
    assert (comps["milestone"] != 0).any() and (comps["cumulative_penalty"] < 0).any()
