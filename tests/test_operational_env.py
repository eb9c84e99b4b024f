"""The operational profile's learned-controller environment (satavoid.operational.env):
observation, linear model vs the nonlinear check, controllers replayed through the env,
determinism, the gymnasium / SB3 checkers, a PPO smoke run."""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.config import ConfigError, parse_params
from satavoid.operational import env as OE
from satavoid.operational.controllers import CdmSeries, rule_based
from satavoid.operational.evaluate import evaluate_chunk

N = 40
P = parse_params({"operational": {"chunk_events": N}})
CFG = P.operational


@pytest.fixture(scope="module")
def loaded():
    src = OE.EventSource(CFG, CFG.seed)
    pairs = src.get(np.arange(N))
    return pairs[0][0], pairs


@pytest.fixture(scope="module")
def rec(loaded):
    # its own copy of the events: evaluate.fly advances ev.agent_r_cdm[:, k0] in place
    ev = OE.EventSource(CFG, CFG.seed).get([0])[0][0]
    return evaluate_chunk(ev, CFG, ("no_action", "rule_based"))


def _core(pairs, **over):
    core = OE.OperationalCore(P, len(pairs), OE.env_params(P, **over))
    core.load(np.arange(len(pairs)), pairs)
    return core


def _run(core, actions):
    """actions (B, K, 3); returns the observations (K + 1, B, D) and the rewards (K, B)."""
    obs, rew = [core.observe()], []
    for k in range(core.K):
        rew.append(core.step(actions[:, k]).reward)
        obs.append(core.observe())
    return np.array(obs), np.array(rew)


def test_observation_fixed_size_finite_for_every_decision(loaded):
    core = _core(loaded[1])
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, (N, core.K, 3)) * (rng.random((N, core.K, 1)) < 0.3)
    obs, rew = _run(core, a)
    # the v1 features, then (v2, params.yaml's default) the fused-history ones
    assert obs.shape == (core.K + 1, N, len(OE.features(core.ep))) and obs.dtype == np.float32
    assert [f[0] for f in OE.features(core.ep)][:OE.OBS_DIM] == [f[0] for f in OE.FEATURES]
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    assert np.abs(obs).max() <= OE.CLIP
    assert len(OE.FEATURES) == OE.OBS_DIM
    # time to TCA decreases; fuel_left and manoeuvres count follow the burns
    names = [f[0] for f in OE.FEATURES]
    t = obs[:, 0, names.index("time_to_tca")]
    assert (np.diff(t[:-1]) < 0).all()
    assert (np.diff(obs[:, :, names.index("fuel_left")], axis=0) <= 0).all()
    fired = (np.linalg.norm(a, axis=-1) >= core.ep.deadband).sum(1)
    assert np.allclose(obs[-1, :, names.index("manoeuvres")] * core.K, fired, atol=1e-5)


def test_noop_reproduces_no_action_pc_final_exactly(loaded, rec):
    core = _core(loaded[1])
    _, rew = _run(core, np.zeros((N, core.K, 3)))
    assert np.array_equal(core.pc_final_linear(), rec["no_action"]["pc_final"])
    out = core.final_check()
    assert np.array_equal(out.pc_final, rec["no_action"]["pc_final"])
    assert np.array_equal(out.collision, rec["no_action"]["collision"])
    assert (out.dv_mps == 0).all() and (rew[:-1] == 0).all()


def _rule_actions(core, ev):
    dv = rule_based(CdmSeries.from_events(ev, CFG.hbr_m), CFG)  # (N, K, 3) ECI
    return np.einsum("nkij,nkj->nki", core.basis, dv) / core.ep.dv_max_mps, dv


def test_rule_burns_through_env_reproduce_evaluate(loaded, rec):
    ev, pairs = loaded
    core = _core(pairs)
    a, dv = _rule_actions(core, ev)
    assert (np.abs(a) <= 1).all()  # the rule's burns fit the action bound
    man = np.linalg.norm(dv, axis=-1).sum(1) > 0
    assert man.sum() >= 2
    _run(core, a)
    out = core.final_check()
    ref = rec["rule_based"]
    np.testing.assert_allclose(out.pc_final, ref["pc_final"], rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(out.dv_mps, ref["dv_mps"], rtol=1e-12)
    np.testing.assert_allclose(out.fuel_kg, ref["fuel_kg"], rtol=1e-9)
    assert np.array_equal(out.box_violation, ref["box_violation"])
    # the env's linear prediction of the rule's final-CDM Pc agrees with the flown one
    lp = np.log10(np.maximum(core.pc_final_linear(), 1e-300))
    ln = np.log10(np.maximum(out.pc_final, 1e-300))
    big = man & (np.maximum(lp, ln) > -8)
    assert big.any() and np.abs(lp - ln)[big].max() < 0.05


def test_linear_prediction_vs_nonlinear_check(loaded):
    core = _core(loaded[1])
    rng = np.random.default_rng(2)
    a = rng.uniform(-1, 1, (N, core.K, 3)) * (rng.random((N, core.K, 1)) < 0.3)
    _run(core, a)
    out = core.final_check()
    err = np.linalg.norm(core.shift - out.shift_m, axis=1)
    size = np.linalg.norm(out.shift_m, axis=1)
    assert size.max() > 1000.0  # km-scale shifts
    # measured (40 events, ~6 random burns of <= 3.5 mm/s each): <= 13.5 m on 0.04-7.6 km
    assert (err <= 0.01 * size + 20.0).all() and np.median(err) < 10.0
    box = core.box_offset_deg()
    assert np.abs(out.dlon_deg).max() > 1e-3
    assert (np.abs(box[:, 0] - out.dlon_deg) <= 0.02 * np.abs(out.dlon_deg) + 5e-5).all()
    assert (np.abs(box[:, 1] - out.dlat_deg) <= 0.02 * np.abs(out.dlat_deg) + 5e-5).all()
    lp = np.log10(np.maximum(core.pc_final_linear(), 1e-300))
    ln = np.log10(np.maximum(out.pc_final, 1e-300))
    big = np.maximum(lp, ln) > -8
    assert big.any() and np.abs(lp - ln)[big].max() < 0.1
    miss_rel = np.abs(core.true_miss_m() - out.miss_true_m)
    assert (miss_rel <= 0.01 * out.miss_true_m + 20.0).all()


def test_deadband_bound_and_fuel_cut():
    core = OE.OperationalCore(P, 3, OE.env_params(P, fuel_budget_kg=1e-4))
    core.mass[:] = CFG.mass_kg
    dv = core.burn_of_action([[0.004, 0.0, 0.0], [2.0, -3.0, 0.5], [0.0, 0.0, 0.0]])
    assert (dv[0] == 0).all() and (dv[2] == 0).all()
    # clipped to the bound, then cut to the fuel budget (rocket equation)
    full = np.linalg.norm([1.0, 1.0, 0.5]) * core.ep.dv_max_mps
    cut = core.ve_mps * np.log(CFG.mass_kg / (CFG.mass_kg - 1e-4))
    assert cut < full
    assert np.linalg.norm(dv[1]) == pytest.approx(cut, rel=1e-9)
    with pytest.raises(ConfigError, match="operational.env.deadband"):
        OE.env_params(P, deadband=1.5)


def test_determinism_same_seed_same_events():
    ep = OE.env_params(P)
    e1, e2 = OE.OperationalEnv(P, ep), OE.OperationalEnv(P, ep)
    o1, i1 = e1.reset(seed=11)
    o2, i2 = e2.reset(seed=11)
    assert np.array_equal(o1, o2) and i1 == i2
    rng = np.random.default_rng(3)
    for _ in range(e1.core.K):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        s1, s2 = e1.step(a), e2.step(a)
        assert np.array_equal(s1[0], s2[0]) and s1[1:4] == s2[1:4]
    o3, _ = e1.reset(seed=12)
    assert not np.array_equal(o1, o3)
    # the VecEnv's rank i plays the same events as the env's positions i
    v = OE.OperationalVecEnv(P, 3, seed=11, ep=ep)
    vo = v.reset()
    for i in range(3):
        o, info = e2.reset(seed=11, options={"index": i})
        assert np.array_equal(vo[i], o) and info["event"] == i


def test_env_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    ep = OE.env_params(P, pool_events=8)
    gym_check(OE.OperationalEnv(P, ep), skip_render_check=True)
    sb3_check(OE.OperationalEnv(P, ep), warn=True)


def test_vecenv_ppo_smoke():
    from stable_baselines3 import PPO

    v = OE.OperationalVecEnv(P, 8, ep=OE.env_params(P, pool_events=40))
    model = PPO("MlpPolicy", v, n_steps=125, batch_size=100, n_epochs=2, seed=0, verbose=0,
                device="cpu")
    model.learn(2000)
    obs = v.reset()
    a, _ = model.predict(obs, deterministic=True)
    assert a.shape == (8, 3) and np.isfinite(a).all()
