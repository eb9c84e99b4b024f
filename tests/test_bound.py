"""The delta-v lower bound (evaluation/bound.py, docs/optimal.md)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from satavoid.controllers.optimal import single_threat_min_dv
from satavoid.env.core import COLLISION, BatchedCore
from satavoid.evaluation import bound as BD
from satavoid.scenario.generator import ScenarioGenerator
from tests.conftest import make_params

R_EFF = 60.0


@pytest.fixture(scope="module")
def params():
    return make_params({"env": {"max_steps": 40}, "physics": {"thrust_frame": "eci"},
                        "training": {"ppo": {"encounter_plane": False}}})


@pytest.fixture(scope="module")
def blueprints(params):
    return ScenarioGenerator(params).build_split("eval", 120)


# ----------------------------------------------------------------------------- pure core
def test_free_space_bound_is_exact_hand_computed():
    # straight-line relative motion: r(t_ca) = b + t_ca dv, so M = t_ca I
    t_ca = 200.0
    b = np.array([[12.0, -9.0, 0.0]])  # |b| = 15 m
    M = t_ca * np.eye(3)[None]
    assert BD.impulse_bound(b, M, R_EFF) == pytest.approx((60.0 - 15.0) / 200.0, rel=1e-15)
    assert BD.impulse_bound(b, M, R_EFF, margin=1e-3) == pytest.approx(0.225 * 0.999, rel=1e-15)
    # several threats: the episode bound is the largest single-threat bound
    b2 = np.array([[12.0, -9.0, 0.0], [0.0, 0.0, 3.0], [80.0, 0.0, 0.0]])
    M2 = np.stack([200.0 * np.eye(3), 150.0 * np.eye(3), 100.0 * np.eye(3)])
    per = BD.single_threat_bound(b2, M2, R_EFF)
    np.testing.assert_allclose(per, [45.0 / 200.0, 57.0 / 150.0, 0.0], rtol=1e-15)
    assert BD.impulse_bound(b2, M2, R_EFF) == pytest.approx(0.38, rel=1e-15)
    # anisotropic sensitivity: the largest singular value sets the bound
    M3 = np.diag([50.0, 300.0, 10.0])[None]
    assert BD.impulse_bound(np.zeros((1, 3)), M3, R_EFF) == pytest.approx(0.2, rel=1e-15)
    # nothing on a collision course
    assert BD.impulse_bound(np.zeros((0, 3)), np.zeros((0, 3, 3)), R_EFF) == 0.0


def test_free_space_bound_is_attained_by_the_impulse_it_describes():
    # dv = bound along b/|b| puts the miss exactly on r_eff: the bound is tight, not loose
    t_ca, b = 180.0, np.array([3.0, 4.0, 0.0])
    dv = BD.impulse_bound(b[None], t_ca * np.eye(3)[None], R_EFF) * b / np.linalg.norm(b)
    assert np.linalg.norm(b + t_ca * dv) == pytest.approx(R_EFF, rel=1e-14)


# ----------------------------------------------------------------------------- physics
def test_linearisation_reproduces_the_planned_encounter_and_free_space_limit(params,
                                                                           blueprints):
    ep, lin = BD.threat_linearisation(params, blueprints)
    assert len(ep) == len(blueprints)  # one threat each by default
    planned = np.array([bp.threat_miss_m[0] for bp in blueprints])
    # b is agent minus debris; the blueprint stores debris minus agent
    np.testing.assert_allclose(lin.b, -planned, atol=1e-5)
    speed = np.array([bp.threat_rel_speed_mps[0] for bp in blueprints])
    np.testing.assert_allclose(np.linalg.norm(lin.w, axis=1), speed, rtol=1e-6)
    tca = np.array([bp.threat_tca_s[0] for bp in blueprints])
    sv = np.linalg.svd(lin.M[:, 0], compute_uv=False)
    # minutes at GEO: almost free space, M = t_ca I to 1e-4
    np.testing.assert_allclose(sv / tca[:, None], 1.0, atol=1e-4)


def test_linear_model_error_is_far_below_the_bound_margin(params, blueprints):
    """Nonlinearity: the true position after an impulse vs b + M dv."""
    worst = 0.0
    for bp in blueprints[:10]:
        ep, lin = BD.threat_linearisation(params, [bp])
        tca = float(bp.threat_tca_s[0])
        table = BD.episode_table(params, bp)
        rng = np.random.default_rng(bp.index)
        dv = rng.normal(size=3)
        dv *= 1.0 / np.linalg.norm(dv)  # 1 m/s: 3-7x the largest bound of the split
        # the kicked agent through the same propagator (its b is the true miss vector)
        lin_kick = BD.linearise(params, bp.agent_r_m, bp.agent_v_mps + dv,
                                bp.debris_r_m[bp.threat_index[0]],
                                bp.debris_v_mps[bp.threat_index[0]], [0.0], [tca], table[None])
        predicted = lin.b[0] + lin.M[0, 0] @ dv
        err = np.linalg.norm(lin_kick.b[0] - predicted) / np.linalg.norm(lin.M[0, 0] @ dv)
        worst = max(worst, err)
    print(f"[measured] worst relative error of the linear model at 1 m/s: {worst:.2e}")
    assert worst < 1e-5  # two orders below the 1e-3 margin of dv_bound_mps


def test_lever_arm_sigma_decreases_with_the_impulse_time(params, blueprints):
    """sigma_max(d r(TCA) / d v(t)) falls as t -> TCA: the impulse at t = 0 is the best case."""
    dt = params.physics.integration_step_s
    for bp in blueprints[:8]:
        tca = float(bp.threat_tca_s[0])
        steps = np.arange(0, int(tca // dt) + 1)
        sig = BD.lever_arm_sigmas(params, bp, steps)[0]
        assert np.all(np.diff(sig) < 0), sig
        # and it is the remaining time to TCA, to 1e-4 (free-space limit)
        np.testing.assert_allclose(sig, tca - steps * dt, rtol=1e-4)


# ----------------------------------------------------------------------------- blueprints
def test_bound_positive_on_collision_courses_zero_when_clear(params, blueprints):
    bounds = BD.dv_bounds(params, blueprints)
    assert bounds.shape == (len(blueprints),)
    ep, lin = BD.threat_linearisation(params, blueprints)
    miss = np.linalg.norm(lin.b, axis=1)
    assert (miss < R_EFF).all()  # default split: miss fraction 0..0.5 of r_eff
    assert (bounds > 0).all()
    tca = np.array([bp.threat_tca_s[0] for bp in blueprints])
    np.testing.assert_allclose(bounds, (R_EFF - miss) / tca * (1 - 1e-3), rtol=1e-4)
    assert BD.dv_bound_mps(params, blueprints[3]) == pytest.approx(bounds[3], rel=1e-12)

    # the same encounters with a smaller object: r_eff = 15 m below the planned miss
    far = [bp.replace(debris_radius_m=5.0) for bp, m in zip(blueprints, miss) if m > 16.0]
    assert len(far) > 10
    assert (BD.dv_bounds(params, far) == 0.0).all()
    near = [bp.replace(debris_radius_m=5.0) for bp, m in zip(blueprints, miss) if m < 14.0]
    assert (BD.dv_bounds(params, near) > 0.0).all()
    none = make_params({"env": {"max_steps": 40}, "scenario": {"collision": {"probability": 0.0}}})
    bps = ScenarioGenerator(none).build_split("eval", 5)
    assert all(not bp.collision_course for bp in bps)
    assert (BD.dv_bounds(none, bps) == 0.0).all()


def test_threats_beyond_the_episode_do_not_count(params, blueprints):
    # TCAs are 170-220 s: after the end
    # (a 10-step episode with TCAs up to step 22 is refused at load: model_copy skips that)
    eci = make_params({"physics": {"thrust_frame": "eci"},
                       "training": {"ppo": {"encounter_plane": False}}})
    short = eci.model_copy(update={"env": eci.env.model_copy(update={"max_steps": 10})})
    assert (BD.dv_bounds(short, blueprints[:5]) == 0.0).all()


def _fly(params, bps, dv_vecs, steps_per_burn):
    """Fly a fixed burn (dv spread evenly over steps_per_burn control steps), then coast."""
    B = len(bps)
    core = BatchedCore(params, B, "eval")
    core.load(np.arange(B), bps)
    a = dv_vecs / (steps_per_burn * core.ctrl_s * params.physics.max_thrust_mps2)
    assert np.abs(a).max() <= 1.0
    k = 0
    while core.active.any():
        core.step(a if k < steps_per_burn else np.zeros((B, 3)))
        k += 1
    return core


def test_no_burn_below_the_bound_avoids_the_collision(params, blueprints):
    """Empirical soundness: the best burn direction at 0.999 x bound still collides, and so do
    random directions, spread burns; the best direction at a little more than the
    minimum the env allows succeeds."""
    bps = blueprints[:60]
    bounds = BD.dv_bounds(params, bps)
    ep, lin = BD.threat_linearisation(params, bps, impulse_steps=(), held_steps=(0,))
    r_eff = np.array([bp.r_eff_m for bp in bps])
    best = single_threat_min_dv(lin.b, lin.w, lin.M[:, 0], r_eff)  # min dv in one step
    u = best / np.linalg.norm(best, axis=1, keepdims=True)
    n_best = np.linalg.norm(best, axis=1)
    assert (n_best > bounds).all()  # a held burn has a shorter lever arm than the impulse
    print(f"[measured] min one-step dv / bound: {np.min(n_best / bounds):.4f} .. "
          f"{np.max(n_best / bounds):.4f}")

    core = _fly(params, bps, u * (0.999 * bounds)[:, None], 1)
    assert (core.outcome == COLLISION).all()
    core = _fly(params, bps, u * (0.999 * bounds)[:, None], 3)
    assert (core.outcome == COLLISION).all()
    rng = np.random.default_rng(5)
    rand = rng.normal(size=(len(bps), 3))
    rand /= np.linalg.norm(rand, axis=1, keepdims=True)
    core = _fly(params, bps, rand * (bounds * rng.uniform(0.2, 0.999, len(bps)))[:, None], 1)
    assert (core.outcome == COLLISION).all()
    # positive control: just above the env's own minimum clears every threat
    core = _fly(params, bps, u * (n_best * 1.001)[:, None], 1)
    assert (core.outcome != COLLISION).all()
    assert (core.dv_cum >= bounds).all()


def test_bound_is_fast(params):
    from satavoid.astro.ephemeris import _cached_table

    bps = ScenarioGenerator(params).build_split("validation", 100)
    _cached_table.cache_clear()  # time the Sun/Moon tables too, as for a fresh split
    t0 = time.perf_counter()
    BD.dv_bounds(params, bps)
    secs = time.perf_counter() - t0
    print(f"[measured] dv_bounds for 100 blueprints: {secs:.3f} s")
    assert secs < 6.0  # well under a minute for 1,000


@pytest.mark.parametrize("name", ["no_action", "rule_based", "impulsive", "optimal"])
def test_no_controller_succeeds_below_the_bound(params, blueprints, name):
    from satavoid.controllers import make_controller

    bps = blueprints[:60]
    bounds = BD.dv_bounds(params, bps)
    ctrl = make_controller(name, params)
    core = BatchedCore(params, len(bps), "eval", capacity=max(bp.n_debris for bp in bps))
    core.load(np.arange(len(bps)), bps)
    ctrl.reset(core, np.arange(len(bps)))
    while core.active.any():
        core.step(ctrl.act(core))
    ok = core.outcome != COLLISION
    print(f"[measured] {name}: {ok.sum()} of {len(bps)} clear, dv / bound on those "
          f"{np.min(core.dv_cum[ok] / bounds[ok]) if ok.any() else float('nan'):.3f}")
    assert (core.dv_cum[ok] >= bounds[ok]).all()


def test_long_horizon_path_takes_the_largest_lever_arm(params, blueprints, monkeypatch):
    """Beyond the proven-monotone horizon the bound uses the sampled maximum over impulse
    times; at these horizons that maximum is the t = 0 value, so nothing changes."""
    bps = blueprints[:5]
    ref = BD.dv_bounds(params, bps)
    monkeypatch.setattr(BD, "MONOTONE_HORIZON_S", 100.0)
    np.testing.assert_allclose(BD.dv_bounds(params, bps), ref, rtol=1e-12)
