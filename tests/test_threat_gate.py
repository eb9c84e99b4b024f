"""The conjunction gate (training.ppo.threat_gate): PPO's throttle is flown only while the
observation shows a threat approaching closer than G collision radii.

The gate reads the observation alone; these tests check it against the core's own encounter
geometry (the top threat's projected miss), and that training, the saved policy and the spec
check all carry the same gate."""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.config import ConfigError, parse_params
from satavoid.controllers.learned import sample_head
from satavoid.controllers.model_spec import ModelSpecError, check_model, save_model
from satavoid.env.action import action_head_of, deadband, gated
from satavoid.env.core import BatchedCore, approaching
from satavoid.env.observation import observe, threat_gate
from satavoid.env.vec_env import ActionHeadVecEnv, SatAvoidVecEnv
from satavoid.scenario.generator import ScenarioGenerator

N_EP = 24


def small(**ppo):
    return parse_params({
        "env": {"max_steps": 60, "obs_debris": 6, "relative_slots": None},
        "scenario": {"max_debris": 6, "n_debris": [2, 6]},
        "training": {"ppo": {"n_envs": 2, "n_steps": 32, "batch_size": 16, "net_arch": [16],
                             **ppo}},
    })


def core_with_episodes(params, n=N_EP, seed=5):
    gen = ScenarioGenerator(params)
    core = BatchedCore(params, n, "eval")
    core.load(np.arange(n), [gen.draw((seed, 0), k, split="eval") for k in range(n)])
    return core


def top_threat(core):
    """(projected miss of the approaching object with the smallest one, or inf; r_eff)
    from the core's geometry, not from the observation."""
    _, _, d, t_star, miss, _ = core.geometry_full()
    appr = approaching(d, t_star, core.params.env.threat_horizon_s)
    return np.where(appr, miss, np.inf).min(axis=1), core.r_eff


def test_gate_agrees_with_the_cores_geometry_along_real_episodes():
    """Fly episodes with a slow radial drift: the gate read from the observation equals
    "the top threat's projected miss < G r_eff", computed from the core's state, at every
    step away from the float32 rounding of the threshold; both states occur."""
    params = small()
    core = core_with_episodes(params)
    seen = {True: 0, False: 0}
    for _ in range(30):
        obs = observe(core)
        miss, r_eff = top_threat(core)
        for g in (1.5, 2.0, 5.0):
            want = miss < g * r_eff
            # the log-miss feature is float32: leave out misses within 1e-5 of the limit
            clear = np.abs(miss / (g * r_eff) - 1.0) > 1e-5
            got = threat_gate(obs, g)
            np.testing.assert_array_equal(got[clear], want[clear])
            for v in (True, False):
                seen[v] += int(np.sum(got == v))
        core.step(np.tile([0.0, 0.02, 0.0], (core.B, 1)))
    assert seen[True] > 20 and seen[False] > 20


def mixed_obs(params):
    """Observations at the start (every threat inside the gate) and after a dodge."""
    core = core_with_episodes(params, n=N_EP // 2)
    first = observe(core)
    for _ in range(25):
        core.step(np.tile([0.0, 0.05, 0.0], (core.B, 1)))
    return np.concatenate([first, observe(core)])


def test_gated_heads_zero_the_throttle_exactly_where_the_gate_is_closed():
    params = small()
    obs = mixed_obs(params)
    g = threat_gate(obs, 2.0)
    assert g.any() and not g.all()
    a = np.random.default_rng(1).uniform(-1, 1, size=(N_EP, 3))
    out = gated(a, obs, 2.0)
    np.testing.assert_array_equal(out[g], a[g])
    assert np.all(out[~g] == 0.0)
    np.testing.assert_array_equal(gated(a, obs, None), a)  # no gate: unchanged
    i, j = int(np.argmax(g)), int(np.argmin(g))  # one open, one closed, single observations
    np.testing.assert_array_equal(gated(a[i], obs[i], 2.0), a[i])
    assert np.all(gated(a[j], obs[j], 2.0) == 0.0)
    np.testing.assert_array_equal(action_head_of(a, obs, 0.3, 2.0),
                                  np.where(g[:, None], deadband(a, 0.3), 0.0))
    np.testing.assert_array_equal(action_head_of(a, obs, 0.3, 2.0, 0.25),
                                  np.where(g[:, None], deadband(a, 0.3), 0.0) * 0.25)
    np.testing.assert_array_equal(action_head_of(a, obs, 0.3, None, 0.25), deadband(a, 0.3) * 0.25)
    with pytest.raises(ValueError, match="needs the observation"):
        gated(a, None, 2.0)
    with pytest.raises(ValueError, match="relative"):
        threat_gate(np.zeros((2, 10)), 2.0)


def test_training_env_flies_the_gated_sample_on_the_observation_it_was_drawn_on():
    params = small(threat_gate=2.0, action_scale=0.5, urgency_tca_s=None, encounter_plane=False)
    base = SatAvoidVecEnv(params, 2, seed=3)
    env = ActionHeadVecEnv(base, sample_head(params, "ppo"))
    obs = env.reset()
    raw = np.array([[0.9, -0.5, 0.7], [-0.4, 0.8, 0.6]])
    for _ in range(40):
        want = action_head_of(raw, obs, 0.05, 2.0, 0.5)
        env.step_async(raw)
        np.testing.assert_array_equal(base._actions, want)
        obs, *_ = env.step_wait()
    # after a checkpoint restore the wrapper recomputes the observation from the core
    base._obs = None
    np.testing.assert_array_equal(base.current_obs(), observe(base.core))


def test_params_validate_the_gate():
    c = small().training.ppo
    assert (c.threat_gate, c.action_scale) == (2.0, 0.2)  # the defaults
    # the paper's head: params-paper-recipe.yaml
    import yaml

    from satavoid.config import REPO_ROOT

    recipe = yaml.safe_load((REPO_ROOT / "params-paper-recipe.yaml").read_text())
    c = parse_params(recipe).training
    assert (c.ppo.threat_gate, c.ppo.action_scale, c.ppo.urgency_tca_s,
            c.ppo.encounter_plane) == (None, 1.0, None, False)
    assert c.curriculum[-1].debris_radius_m == 100.0
    for bad in (0.0, 1.5):
        with pytest.raises(ConfigError, match="training.ppo.action_scale"):
            small(action_scale=bad)
    with pytest.raises(ConfigError, match="training.ppo.threat_gate"):
        small(threat_gate=1.0)
    with pytest.raises(ConfigError, match="training.ppo.threat_gate"):
        parse_params({"env": {"observation": "paper"},
                      "training": {"ppo": {"threat_gate": 2.0}}})


def test_the_gate_is_in_the_saved_model_and_checked_against_params(tmp_path):
    from stable_baselines3 import PPO

    from satavoid.training import ppo

    params = small(threat_gate=2.5, action_scale=0.4)
    env = ppo.spec(params).wrap_env(SatAvoidVecEnv(params, 2, seed=1))
    model = ppo.make_model(params, env)
    import torch

    torch.manual_seed(0)
    with torch.no_grad():  # outputs spread over the throttle, most outside the deadband
        model.policy.action_net.weight.normal_(0.0, 0.5)
    path = save_model(model, tmp_path / "m.zip", params, "ppo")
    loaded = PPO.load(str(path), device="cpu")
    assert loaded.policy.threat_gate == 2.5 and loaded.policy.action_scale == 0.4
    obs = mixed_obs(params)
    act, _ = loaded.predict(obs, deterministic=True)
    closed = ~threat_gate(obs, 2.5)
    assert closed.any() and np.all(act[closed] == 0.0)
    assert np.any(act[~closed] != 0.0) and np.max(np.abs(act)) <= 0.4
    check_model(path, params, "ppo")
    for other in (None, 3.0):
        with pytest.raises(ModelSpecError, match="training.ppo.threat_gate"):
            check_model(path, small(threat_gate=other, action_scale=0.4), "ppo")
    with pytest.raises(ModelSpecError, match="training.ppo.action_scale"):
        check_model(path, small(threat_gate=2.5), "ppo")
