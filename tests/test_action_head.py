"""PPO's action head beyond the gate: the urgency authority (training.ppo.urgency_tca_s),
the encounter plane (training.ppo.encounter_plane), and the curriculum's warning time
(training.curriculum[i].ttc_steps).

The authority grows as clip(T / tca, action_scale, 1) with tca the top threat's time to
closest approach read from the observation; these tests check the tca it reads against the
core's own encounter geometry, the head's formula and its limits, that training and the
saved model apply the same head, and that a stage's warning time is what its draws get."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from satavoid.astro.dynamics import rtn_basis
from satavoid.config import ConfigError, parse_params
from satavoid.controllers.learned import sample_head
from satavoid.controllers.model_spec import SPEC_FILE, ModelSpecError, check_model, save_model
from satavoid.env.action import action_head_of, authority, deadband, encounter_plane, gated
from satavoid.env.core import approaching
from satavoid.env.observation import observe, threat_direction, threat_tca_s
from satavoid.env.vec_env import ActionHeadVecEnv, SatAvoidVecEnv
from satavoid.scenario.generator import ScenarioGenerator, Stage
from satavoid.training.curriculum import Curriculum
from tests.test_threat_gate import core_with_episodes, small  # the same small setup


def test_threat_tca_agrees_with_the_cores_geometry_along_real_episodes():
    """The tca the head reads equals the core's time to closest approach of the approaching
    object with the smallest projected miss (capped at env.threat_horizon_s), to float32
    rounding; 0 when nothing approaches. Both cases occur."""
    params = small()
    core = core_with_episodes(params)
    horizon = params.env.threat_horizon_s
    seen_some = seen_none = 0
    for _ in range(30):
        got = threat_tca_s(observe(core))
        _, _, d, t_star, miss, _ = core.geometry_full()
        appr = approaching(d, t_star, horizon)
        m = np.where(appr, miss, np.inf)
        top = np.argmin(m, axis=1)
        has = np.isfinite(m.min(axis=1))
        want = np.where(has, np.minimum(t_star[np.arange(core.B), top], horizon), 0.0)
        np.testing.assert_allclose(got[has], want[has], rtol=1e-6, atol=1e-3)
        assert np.all(got[~has] == 0.0)
        seen_some += int(has.sum())
        seen_none += int((~has).sum())
        core.step(np.zeros((core.B, 3)))
    assert seen_some > 50 and seen_none > 20


def coasting_obs(params):
    """Observations of coasting episodes at several steps: threats 200 s out, close, past."""
    core = core_with_episodes(params)
    out = []
    for k in range(26):
        if k in (0, 12, 16, 18, 19, 25):
            out.append(observe(core))
        core.step(np.zeros((core.B, 3)))
    return np.concatenate(out)


def test_authority_formula_and_limits():
    params = small()
    obs = coasting_obs(params)
    tca = threat_tca_s(obs)
    for lo, hi in ((0, 0), (1e-9, 30), (30, 150), (150, 1e9)):  # every branch occurs
        assert np.any((tca >= lo) & (tca <= hi)), (lo, hi)
    a = authority(obs, 0.2, 30.0)[:, 0]
    want = np.where(tca > 0, np.clip(30.0 / np.where(tca > 0, tca, 1.0), 0.2, 1.0), 0.2)
    np.testing.assert_array_equal(a, want)
    assert np.all((a >= 0.2) & (a <= 1.0))
    assert authority(obs, 0.2, None) == 0.2
    # synthetic rows: tca 10 s, 60 s, 150 s, 1000 s, none -> 1, 0.5, 0.2, 0.2, 0.2
    rows = np.repeat(obs[:1], 5, axis=0)
    from satavoid.env.observation import F_MASK, F_TCA, GLOBAL_FEATURES, TCA_SCALE_S

    rows[:, GLOBAL_FEATURES + F_TCA] = np.array([10.0, 60.0, 150.0, 1000.0, 0.0]) / TCA_SCALE_S
    rows[:, GLOBAL_FEATURES + F_MASK] = [1, 1, 1, 1, 0]
    np.testing.assert_allclose(authority(rows, 0.2, 30.0)[:, 0], [1.0, 0.5, 0.2, 0.2, 0.2],
                               rtol=1e-6)
    # the whole head: deadband, gate, then the per-row authority
    x = np.random.default_rng(2).uniform(-1, 1, size=(len(obs), 3))
    np.testing.assert_array_equal(action_head_of(x, obs, 0.1, 2.0, 0.2, 30.0),
                                  gated(deadband(x, 0.1), obs, 2.0) * authority(obs, 0.2, 30.0))
    np.testing.assert_array_equal(action_head_of(x, obs, 0.1, 2.0, 0.2, None),
                                  gated(deadband(x, 0.1), obs, 2.0) * 0.2)
    one = action_head_of(x[3], obs[3], 0.1, 2.0, 0.2, 30.0)  # one observation
    np.testing.assert_array_equal(one.reshape(-1), action_head_of(x, obs, 0.1, 2.0, 0.2, 30.0)[3])
    with pytest.raises(ValueError, match="needs the observation"):
        authority(None, 0.2, 30.0)
    with pytest.raises(ValueError, match="relative"):
        threat_tca_s(np.zeros((2, 10)))


def test_a_short_warning_gets_the_miss_a_long_one_does():
    """The point of the head: one step's burn at tca t moves the predicted miss by about
    max_thrust dt authority(t) t, and with authority T / t that is the same at every tca
    between T (full throttle) and T / action_scale (the floor)."""
    params = small()
    dt = params.physics.control_interval_s
    acc = params.physics.max_thrust_mps2
    from satavoid.env.observation import F_MASK, F_TCA, GLOBAL_FEATURES, TCA_SCALE_S

    obs = np.zeros((4, GLOBAL_FEATURES + 16), dtype=np.float32)
    t = np.array([40.0, 60.0, 90.0, 120.0])
    obs[:, GLOBAL_FEATURES + F_TCA] = t / TCA_SCALE_S
    obs[:, GLOBAL_FEATURES + F_MASK] = 1
    bought = acc * dt * authority(obs, 0.2, 30.0)[:, 0] * t
    np.testing.assert_allclose(bought, acc * dt * 30.0, rtol=1e-6)


def test_training_env_flies_the_urgency_sample_on_the_observation_it_was_drawn_on():
    # no gate: the threat stays the top one until it passes (a gate would close on the dodge)
    params = small(threat_gate=None, action_scale=0.2, urgency_tca_s=30.0, encounter_plane=False)
    base = SatAvoidVecEnv(params, 2, seed=3)
    env = ActionHeadVecEnv(base, sample_head(params, "ppo"))
    obs = env.reset()
    raw = np.array([[0.9, -0.5, 0.7], [-0.4, 0.8, 0.6]])
    scaled = 0
    for _ in range(40):
        want = action_head_of(raw, obs, 0.05, None, 0.2, 30.0)
        env.step_async(raw)
        np.testing.assert_array_equal(base._actions, want)
        scaled += int(np.any(np.abs(want) > 0.2 * np.abs(deadband(raw, 0.05)) + 1e-12))
        obs, *_ = env.step_wait()
    assert scaled > 0  # the authority rose above action_scale at some step


def test_params_validate_urgency_and_stage_warning_time():
    c = small().training.ppo
    assert c.urgency_tca_s == 45.0  # the default
    assert small(urgency_tca_s=None).training.ppo.urgency_tca_s is None
    for bad in (0.0, -5.0):
        with pytest.raises(ConfigError, match="training.ppo.urgency_tca_s"):
            small(urgency_tca_s=bad)
    with pytest.raises(ConfigError, match="training.ppo.urgency_tca_s"):
        parse_params({"env": {"observation": "paper"},
                      "training": {"ppo": {"threat_gate": None}}})
    stages = [{"name": "a", "steps": 10, "collision_probability": 1.0, "debris_radius_m": 50.0,
               "ttc_steps": [10, 30]}]
    p = parse_params({"training": {"curriculum": stages}})
    assert p.training.curriculum[0].ttc_steps == (10, 30)
    with pytest.raises(ConfigError, match=r"training.curriculum.0.ttc_steps"):
        parse_params({"training": {"curriculum": [{**stages[0], "ttc_steps": [30, 10]}]}})
    with pytest.raises(ConfigError, match=r"training.curriculum.0.ttc_steps.*max_episode_steps"):
        parse_params({"training": {"curriculum": [{**stages[0], "ttc_steps": [10, 100]}]}})


def test_a_stage_warning_time_is_what_its_draws_get():
    params = small()
    stage = Curriculum([parse_params({"training": {"curriculum": [
        {"name": "a", "steps": 10, "collision_probability": 1.0, "debris_radius_m": 50.0,
         "ttc_steps": [30, 40]}]}}).training.curriculum[0]]).phases[0].stage
    assert stage.ttc_steps == (30, 40)
    gen = ScenarioGenerator(params)
    dt = params.physics.control_interval_s
    staged = [gen.draw((9, 0), k, stage=stage) for k in range(40)]
    plain = [gen.draw((9, 0), k, stage=Stage(name="a", collision_probability=1.0,
                                            debris_radius_m=50.0)) for k in range(40)]
    tca = np.concatenate([bp.threat_tca_s for bp in staged])
    assert len(tca) == 40 and np.all((tca > 29 * dt) & (tca < 40 * dt))
    lo, hi = params.scenario.collision.ttc_steps
    tca0 = np.concatenate([bp.threat_tca_s for bp in plain])
    assert np.all((tca0 > (lo - 1) * dt) & (tca0 < hi * dt))
    # everything else of the draw is the stage-less one: the same random stream
    assert [bp.epoch_utc for bp in staged] == [bp.epoch_utc for bp in plain]


def test_urgency_is_in_the_saved_model_and_checked_against_params(tmp_path):
    from stable_baselines3 import PPO

    from satavoid.training import ppo

    params = small(threat_gate=2.0, action_scale=0.2, urgency_tca_s=45.0)
    env = ppo.spec(params).wrap_env(SatAvoidVecEnv(params, 2, seed=1))
    model = ppo.make_model(params, env)
    path = save_model(model, tmp_path / "m.zip", params, "ppo")
    loaded = PPO.load(str(path), device="cpu")
    assert loaded.policy.urgency_tca_s == 45.0
    check_model(path, params, "ppo")
    for other in (None, 30.0):
        with pytest.raises(ModelSpecError, match="training.ppo.urgency_tca_s"):
            check_model(path, small(threat_gate=2.0, urgency_tca_s=other), "ppo")
    # a model recorded before the key existed was trained without urgency: it loads with
    # urgency_tca_s None and is refused with any other value
    params0 = small(threat_gate=2.0, urgency_tca_s=None)
    model0 = ppo.make_model(params0, ppo.spec(params0).wrap_env(SatAvoidVecEnv(params0, 2,
                                                                               seed=1)))
    old = save_model(model0, tmp_path / "old.zip", params0, "ppo")
    legacy = tmp_path / "legacy.zip"
    with zipfile.ZipFile(old) as zin, zipfile.ZipFile(legacy, "w") as zout:
        for item in zin.infolist():
            raw = zin.read(item.filename)
            if item.filename == SPEC_FILE:
                spec = json.loads(raw)
                del spec["keys"]["training.ppo.urgency_tca_s"]
                raw = json.dumps(spec).encode()
            if item.filename == "data":
                data = json.loads(raw)
                data["policy_kwargs"].pop("urgency_tca_s", None)
                raw = json.dumps(data).encode()
            zout.writestr(item, raw)
    check_model(legacy, params0, "ppo")
    with pytest.raises(ModelSpecError, match="training.ppo.urgency_tca_s"):
        check_model(legacy, small(threat_gate=2.0, urgency_tca_s=30.0), "ppo")


def top_index(core):
    _, _, d, t_star, miss, _ = core.geometry_full()
    m = np.where(approaching(d, t_star, core.params.env.threat_horizon_s), miss, np.inf)
    return np.argmin(m, axis=1), np.isfinite(m.min(axis=1))


def test_threat_direction_is_the_top_threats_relative_velocity_in_rtn():
    """Against the core's state: the top threat's relative velocity rotated into the agent's
    RTN frame, normalised (float32 rounding); zero when nothing approaches."""
    params = small()
    core = core_with_episodes(params)
    seen = np.zeros(2, int)
    for _ in range(3):
        u = threat_direction(observe(core))
        top, has = top_index(core)
        rel_v = core.geometry_full()[1][np.arange(core.B), top]
        want = np.einsum("bij,bj->bi", rtn_basis(core.agent_r, core.agent_v), rel_v)
        want /= np.linalg.norm(want, axis=1, keepdims=True)
        np.testing.assert_allclose(u[has], want[has], atol=2e-6)
        assert np.all(u[~has] == 0.0)
        seen += [has.sum(), (~has).sum()]
        for _ in range(12):
            core.step(np.zeros((core.B, 3)))
    assert seen[0] > 30 and seen[1] > 5, seen


def test_a_burn_along_the_relative_velocity_leaves_the_miss_and_the_plane_head_removes_it():
    """The physics the encounter plane rests on, on the core's own dynamics (gravity,
    J2, Sun and Moon): one step of thrust along the top threat's relative velocity moves its
    projected miss by under 2 % of what the same thrust across it does. The head's output
    has no component along that direction, and a throttle along it becomes zero."""
    params = small()
    dirs = threat_direction(observe(core_with_episodes(params)))
    base = core_with_episodes(params)
    top, has = top_index(base)
    rows = np.arange(base.B)

    def miss_after(throttle):
        c = core_with_episodes(params)
        c.step(throttle)
        return c.geometry_full()[4][rows, top]

    m0 = miss_after(np.zeros((base.B, 3)))
    perp = np.cross(dirs, np.tile([0.0, 0.0, 1.0], (base.B, 1)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    along = np.abs(miss_after(0.3 * dirs) - m0)
    across = np.abs(miss_after(0.3 * perp) - m0)
    ok = has & (across > 1.0)
    assert ok.sum() > 10
    assert np.all(along[ok] < 0.02 * across[ok]), np.max(along[ok] / across[ok])
    x = np.random.default_rng(4).uniform(-1, 1, size=(base.B, 3))
    obs = observe(base)
    out = encounter_plane(x, obs)
    np.testing.assert_allclose(np.einsum("ij,ij->i", out, dirs)[has & (np.abs(out) < 1).all(1)],
                               0.0, atol=1e-12)
    assert np.all(np.abs(out) <= 1.0)
    np.testing.assert_allclose(encounter_plane(0.5 * dirs, obs)[has], 0.0, atol=1e-12)
    np.testing.assert_array_equal(encounter_plane(x, obs)[~has], x[~has])
    full = action_head_of(x, obs, 0.05, 2.0, 0.2, 30.0, True)
    np.testing.assert_array_equal(
        full, encounter_plane(gated(deadband(x, 0.05), obs, 2.0), obs) * authority(obs, 0.2, 30.0))
    with pytest.raises(ValueError, match="needs the observation"):
        encounter_plane(x, None)


def test_params_validate_the_encounter_plane_and_it_is_in_the_model(tmp_path):
    from stable_baselines3 import PPO

    from satavoid.training import ppo

    assert small().training.ppo.encounter_plane is True  # the default
    with pytest.raises(ConfigError, match="training.ppo.encounter_plane"):
        parse_params({"physics": {"thrust_frame": "eci"},
                      "training": {"ppo": {"encounter_plane": True}}})
    params = small(encounter_plane=True)
    env = ppo.spec(params).wrap_env(SatAvoidVecEnv(params, 2, seed=1))
    path = save_model(ppo.make_model(params, env), tmp_path / "m.zip", params, "ppo")
    loaded = PPO.load(str(path), device="cpu")
    assert loaded.policy.encounter_plane is True
    obs = coasting_obs(params)
    act, _ = loaded.predict(obs, deterministic=True)
    u = threat_direction(obs)
    inside = (np.abs(act) < loaded.policy.action_scale * 0.999).all(axis=1)
    np.testing.assert_allclose(np.einsum("ij,ij->i", act, u)[inside], 0.0, atol=1e-9)
    check_model(path, params, "ppo")
    with pytest.raises(ModelSpecError, match="training.ppo.encounter_plane"):
        check_model(path, small(encounter_plane=False), "ppo")
