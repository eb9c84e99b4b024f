import math

import gymnasium
import numpy as np
import pytest

import satavoid
from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.env.core import COLLISION, BatchedCore
from satavoid.env.gym_env import SatAvoidEnv
from satavoid.env.reward import COMPONENTS
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.scenario.blueprint import Blueprint, BlueprintError
from satavoid.scenario.generator import ScenarioGenerator
from tests.conftest import make_params


@pytest.fixture(scope="module")
def params():
    return make_params({"env": {"max_steps": 60}})


def _geo_state():
    r = np.array([C.R_GEO_M, 0.0, 0.0])
    v = np.array([0.0, math.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M), 0.0])
    return r, v


def _blueprint(debris_r, debris_v, threats=(), **kw):
    r, v = _geo_state()
    k = len(threats)
    base = dict(split="test", index=0, seed=0, epoch_utc="2024-12-03T00:00:00", agent_r_m=r,
                agent_v_mps=v, agent_mass_kg=1000.0, agent_fuel_kg=300.0,
                debris_r_m=debris_r, debris_v_mps=debris_v, threat_index=list(threats),
                threat_tca_s=[100.0] * k, threat_miss_m=np.zeros((k, 3)),
                threat_rel_speed_mps=[1.0] * k, debris_radius_m=50.0, sat_radius_m=5.0,
                margin_m=5.0)
    base.update(kw)
    return Blueprint(**base)


def test_gymnasium_make_and_checkers(params):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gymnasium.make(satavoid.ENV_ID, params=params)
    check_env(env.unwrapped)
    sb3_check_env(SatAvoidEnv(params), warn=True)


def _rollout(env, seed, actions):
    out = []
    obs, _ = env.reset(seed=seed)
    out.append(obs)
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out.append((obs, r, te, tr, info))
        if te or tr:
            break
    return out


def test_identical_seeds_identical_episodes(params):
    acts = np.random.default_rng(0).uniform(-1, 1, (40, 3))
    a = _rollout(SatAvoidEnv(params), 11, acts)
    b = _rollout(SatAvoidEnv(params), 11, acts)
    c = _rollout(SatAvoidEnv(params), 12, acts)
    assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], c[0])
    for x, y in zip(a[1:], b[1:]):
        assert np.array_equal(x[0], y[0]) and x[1:4] == y[1:4] and x[4] == y[4]


def test_blueprint_replay_gym_equals_batched_core(params):
    bps = ScenarioGenerator(params).build_split("eval", 3)
    acts = np.random.default_rng(1).uniform(-1, 1, (20, 3))
    env = SatAvoidEnv(params, reward_set="eval")
    core = BatchedCore(params, 3, "eval", capacity=params.scenario.max_debris)
    core.load(np.arange(3), bps)
    env.reset(options={"blueprint": bps[1]})
    for a in acts:
        if not core.active[1]:
            break
        _, r, *_ = env.step(a)
        res = core.step(np.tile(a, (3, 1)))
        assert np.array_equal(env.core.agent_r[0], core.agent_r[1])
        assert np.array_equal(env.core.debris_r[0], core.debris_r[1])
        assert r == res.reward[1]


def test_fuel_and_delta_v_follow_the_rocket_equation(params):
    bp = _blueprint(np.zeros((0, 3)), np.zeros((0, 3)))
    core = BatchedCore(params, 1, "eval")
    core.load([0], [bp])
    m0 = core.mass[0]
    dv_total = 0.0
    for a in ([1, 0, 0], [0.5, -0.5, 0.25], [0, 0, 0], [-1, -1, -1]):
        res = core.step(np.array([a], float))
        dv = np.linalg.norm(np.clip(a, -1, 1)) * 0.15 * 10.0
        assert res.dv_mps[0] == pytest.approx(dv, rel=1e-12)
        dv_total += dv
    used = m0 - core.mass[0]
    expect = m0 * (1 - math.exp(-dv_total / (300.0 * C.G0_MPS2)))
    assert used == pytest.approx(expect, rel=1e-12)
    assert core.fuel0[0] - core.fuel[0] == pytest.approx(expect, rel=1e-12)
    assert core.dv_cum[0] == pytest.approx(dv_total, rel=1e-12)


def test_fuel_runs_out_then_episode_ends(params):
    bp = _blueprint(np.zeros((0, 3)), np.zeros((0, 3)), agent_fuel_kg=2.0)
    core = BatchedCore(params, 1, "eval")
    core.load([0], [bp])
    cap = 300 * C.G0_MPS2 * math.log(1000.0 / 998.0)
    while core.active[0]:
        res = core.step(np.ones((1, 3)))
    assert res.outcome[0] == 3  # fuel_depleted
    assert core.dv_cum[0] == pytest.approx(cap, rel=1e-9)
    assert core.fuel[0] == pytest.approx(0.0, abs=1e-9)


def test_reward_components_add_up(params):
    env = SatAvoidEnv(params)
    env.reset(seed=5)
    rng = np.random.default_rng(2)
    for _ in range(30):
        _, r, te, tr, info = env.step(rng.uniform(-1, 1, 3))
        assert r == pytest.approx(sum(info[c] for c in COMPONENTS), rel=1e-12, abs=1e-12)
        if te or tr:
            break


def test_fast_pass_between_samples_is_a_collision(params):
    """A 1.5 km/s debris passes straight through the satellite between two samples."""
    r, v = _geo_state()
    # closest approach 4.3 s into the first 10 s step, 3 m off: both samples ~6 km and ~8.5 km
    rel_v = np.array([0.0, 0.0, 1500.0])
    rel_r = -rel_v * 4.3 + np.array([3.0, 0.0, 0.0])
    bp = _blueprint((r + rel_r)[None], (v + rel_v)[None], threats=[0])
    core = BatchedCore(params, 1, "eval")
    core.load([0], [bp])
    d0 = np.linalg.norm(core.debris_r[0, 0] - core.agent_r[0])
    res = core.step(np.zeros((1, 3)))
    d1 = np.linalg.norm(core.debris_r[0, 0] - core.agent_r[0])
    assert d0 > 5000 and d1 > 5000  # both samples are far outside r_eff = 60 m
    assert res.outcome[0] == COLLISION
    assert res.d_min_m[0] < 10.0
    # a sampled-only check would have missed it; the same pass offset by 200 m is no hit
    bp2 = _blueprint((r + rel_r + [200.0, 0, 0])[None], (v + rel_v)[None])
    core.load([0], [bp2])
    res = core.step(np.zeros((1, 3)))
    assert res.outcome[0] != COLLISION and 150 < res.d_min_m[0] < 250


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0]])
def test_bad_actions_raise(params, bad):
    env = SatAvoidEnv(params)
    env.reset(seed=1)
    with pytest.raises(D.InvalidActionError, match="NaN or inf"):
        env.step(np.array(bad))


def test_wrong_shapes_and_blueprints_raise(params):
    env = SatAvoidEnv(params)
    env.reset(seed=1)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    vec = SatAvoidVecEnv(params, 2, seed=3)
    vec.reset()
    with pytest.raises(ValueError, match="shape"):
        vec.step(np.zeros((3, 3)))
    bp = ScenarioGenerator(params).draw(1, 0)
    rec = bp.to_record()
    rec["schema_version"] = 99
    with pytest.raises(BlueprintError, match="schema version"):
        env.reset(options={"blueprint": rec})
    many = 101
    r, v = _geo_state()
    big = _blueprint(r + np.arange(1, many + 1)[:, None] * [1e4, 0, 0], np.tile(v, (many, 1)))
    with pytest.raises(BlueprintError, match="observation holds"):
        env.reset(options={"blueprint": big})


def test_vec_env_auto_resets_and_is_reproducible(params):
    def run(seed):
        vec = SatAvoidVecEnv(params, 3, seed=seed)
        obs = [vec.reset()]
        rng = np.random.default_rng(0)
        done_infos = []
        for _ in range(70):
            o, r, d, infos = vec.step(rng.uniform(-1, 1, (3, 3)))
            obs.append(o)
            done_infos += [i for i, x in zip(infos, d) if x]
        return np.stack(obs), done_infos

    a, ia = run(9)
    b, ib = run(9)
    assert np.array_equal(a, b)
    assert ia and all("terminal_observation" in i and "episode" in i for i in ia)
    c, _ = run(10)
    assert not np.array_equal(a, c)


def test_set_stage_applies_to_next_reset(params):
    env = SatAvoidEnv(params)
    env.set_stage(debris_radius_m=25.0, collision_probability=0.0, name="basic")
    env.reset(seed=2)
    assert env.blueprint.debris_radius_m == 25.0 and not env.blueprint.collision_course


def test_cumulative_penalty_totals_the_budget_overrun(params):
    """The episode's cumulative penalty is c_sum (total dv - v_soft)^1.3, charged as spent."""
    bp = _blueprint(np.zeros((0, 3)), np.zeros((0, 3)))
    core = BatchedCore(params, 1, "train")
    core.load([0], [bp])
    total = 0.0
    for k in range(25):
        res = core.step(np.array([[1.0, 0.0, 0.0]]) if k < 20 else np.zeros((1, 3)))
        total += res.components["cumulative_penalty"][0]
        if k >= 20:  # coasting after the overrun costs nothing more
            assert res.components["cumulative_penalty"][0] == 0.0
    rc, c = params.reward, params.reward.train
    expect = -c.cumulative * (core.dv_cum[0] - rc.soft_dv_budget_mps) ** rc.cumulative_exponent
    assert core.dv_cum[0] == pytest.approx(30.0)
    assert total == pytest.approx(expect, rel=1e-9)


def test_projected_miss_is_the_top_threats(params_factory):
    """d_pm is the projected miss of the approaching object with the smallest miss, not of
    the nearest object; with nothing approaching the term sits at its cap."""
    r, v = _geo_state()
    near_rec = (np.array([0.0, 0.0, 2000.0]), np.array([0.0, 0.0, 3.0]))  # 2 km, receding
    threat = (np.array([0.0, 6000.0, 140.0]), np.array([0.0, -30.0, 0.0]))  # miss 140 m
    bystander = (np.array([0.0, -90_000.0, 9000.0]), np.array([0.0, 30.0, 0.0]))  # 9 km
    deb_r = np.array([r + near_rec[0], r + threat[0], r + bystander[0]])
    deb_v = np.array([v + near_rec[1], v + threat[1], v + bystander[1]])
    for mode, want in (("threat", 140.0), ("nearest", 2000.0 + 30.0)):
        p = params_factory({"env": {"max_steps": 60}, "reward": {"projected_miss_of": mode}})
        core = BatchedCore(p, 1, "eval", capacity=3)
        core.load([0], [_blueprint(deb_r, deb_v, threats=[1])])
        res = core.step(np.zeros((1, 3)))
        assert res.projected_miss_m[0] == pytest.approx(want, abs=1.0), mode
        cap = p.reward.eval.projected_miss * min(want - 60.0, p.reward.projected_cap_m)
        assert res.components["projected_miss"][0] == pytest.approx(cap, rel=1e-3)
    # nothing approaching (the receding object only): the term is at its cap
    p = params_factory({"env": {"max_steps": 60}})
    core = BatchedCore(p, 1, "eval", capacity=1)
    core.load([0], [_blueprint(deb_r[:1], deb_v[:1])])
    res = core.step(np.zeros((1, 3)))
    assert np.isinf(res.projected_miss_m[0])
    assert res.components["projected_miss"][0] == pytest.approx(
        p.reward.eval.projected_miss * p.reward.projected_cap_m)
