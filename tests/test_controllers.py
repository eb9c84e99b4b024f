"""Baseline controllers (src/satavoid/controllers/): rule-based, impulsive, learned, registry.

Encounters are hand-built: the agent sits in GEO, its no-thrust state at TCA is propagated
with the simulator's own force model and integrator, the debris is put there (plus a miss
vector) with a chosen relative velocity and propagated back to t = 0, so the coasting agent
really collides at TCA.
"""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.controllers import CONTROLLER_NAMES, make_controller
from satavoid.controllers.impulsive import ImpulsiveController
from satavoid.controllers.learned import SB3Policy, dqn_action_table
from satavoid.controllers.model_spec import save_model
from satavoid.controllers.rule_based import RuleBasedController
from satavoid.env.action import action_head_of
from satavoid.env.core import COLLISION, BatchedCore
from satavoid.scenario.blueprint import Blueprint
from satavoid.scenario.generator import ScenarioGenerator, episode_duration_s
from tests.conftest import make_params

EPOCH = "2024-12-03T00:00:00"
R_HAT, T_HAT, N_HAT = np.eye(3)  # RTN axes at TCA


@pytest.fixture(scope="module")
def params():
    return make_params({"env": {"max_steps": 40}, "physics": {"thrust_frame": "eci"},
                        "training": {"ppo": {"encounter_plane": False}}})


def encounter(p, direction_rtn, speed, tca_s, miss_rtn=(0.0, 0.0, 0.0), extra=()) -> Blueprint:
    """One debris on a collision course: relative velocity (debris minus agent) of `speed`
    along `direction_rtn` and miss vector `miss_rtn`, both in the agent's RTN frame at TCA.
    `extra`: further (r, v) debris states given relative to the agent at t = 0."""
    gen = ScenarioGenerator(p)
    r0 = np.array([C.R_GEO_M, 0.0, 0.0])
    v0 = np.array([0.0, np.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M), 0.0])
    table = ephemeris_table(EPOCH, episode_duration_s(p) + p.physics.control_interval_s,
                            p.physics.ephemeris_grid_s, p.physics.ephemeris)
    ra, va = gen._agent_at(r0, v0, tca_s, table)
    basis = D.rtn_basis(ra, va)
    u = basis.T @ np.asarray(direction_rtn, float)
    m = basis.T @ np.asarray(miss_rtn, float)
    rd, vd = gen._propagate(ra + m, va + speed * u, tca_s, 0.0, table)
    deb_r = [rd] + [r0 + np.asarray(r, float) for r, _ in extra]
    deb_v = [vd] + [v0 + np.asarray(v, float) for _, v in extra]
    sc = p.scenario
    return Blueprint(
        split="eval", index=0, seed=0, epoch_utc=EPOCH, agent_r_m=r0, agent_v_mps=v0,
        agent_mass_kg=sc.agent_mass_kg, agent_fuel_kg=sc.agent_fuel_kg,
        debris_r_m=np.array(deb_r), debris_v_mps=np.array(deb_v), threat_index=[0],
        threat_tca_s=[tca_s], threat_miss_m=m[None], threat_rel_speed_mps=[speed],
        debris_radius_m=sc.debris_radius_m, sat_radius_m=sc.sat_radius_m, margin_m=sc.margin_m,
    )


def run(p, ctrl, bps, capacity=None, record=False):
    """Run the controller on the blueprints; returns the core and the (step, action) log."""
    B = len(bps)
    core = BatchedCore(p, B, "eval", capacity=capacity or max(bp.n_debris for bp in bps))
    core.load(np.arange(B), bps)
    ctrl.reset(core, np.arange(B))
    log = []
    while core.active.any():
        a = ctrl.act(core)
        assert a.shape == (B, 3)
        assert np.isfinite(a).all()
        assert (np.abs(a) <= 1.0).all()
        if record:
            log.append((core.active.copy(), a.copy()))
        core.step(a)
    return core, log


def first_burn(p, ctrl, bp):
    """Core state and action at the first step where the controller thrusts."""
    core = BatchedCore(p, 1, "eval", capacity=bp.n_debris)
    core.load([0], [bp])
    ctrl.reset(core, [0])
    while core.active[0]:
        a = ctrl.act(core)
        if np.any(a != 0):
            return core, a[0]
        core.step(a)
    raise AssertionError("the controller never thrust")


def collided(core) -> np.ndarray:
    return core.outcome == COLLISION


# --------------------------------------------------------------------------- (a) head-on
HEAD_ON = (-T_HAT, 500.0, 200.0)  # debris comes from ahead along -along-track, 500 m/s


def test_head_on_no_action_collides_impulsive_avoids(params):
    bp = encounter(params, *HEAD_ON)
    core, _ = run(params, make_controller("no_action", params), [bp])
    assert collided(core)[0]
    core, _ = run(params, make_controller("impulsive", params), [bp])
    assert not collided(core)[0]
    r_eff = bp.r_eff_m
    assert core.d_min_ep[0] > 1.5 * r_eff  # the planned clearance is 2 r_eff


def test_head_on_impulsive_first_burn_perpendicular_with_planned_magnitude(params):
    bp = encounter(params, *HEAD_ON)
    cfg = params.controllers.impulsive
    core, a = first_burn(params, ImpulsiveController(params), bp)
    assert core.steps[0] == 0  # the projected miss is below d_req from the start
    rel_r, rel_v = core.relative()
    r, v = rel_r[0, 0], rel_v[0, 0]
    cos = a @ v / (np.linalg.norm(a) * np.linalg.norm(v))
    assert abs(cos) < 0.1
    t_star = np.clip(-(r @ v) / (v @ v), cfg.min_time_s, cfg.horizon_s)
    assert t_star == pytest.approx(200.0, abs=0.5)
    miss = np.linalg.norm(r + v * t_star)
    d_req = cfg.clearance_factor * bp.r_eff_m
    expected = min(2.0 * (d_req - miss) / t_star**2 / params.physics.max_thrust_mps2, 1.0)
    assert miss < 1.0  # head-on with zero planned miss: the paper's 2 d_req / t*^2
    assert np.linalg.norm(a) == pytest.approx(expected, rel=1e-9)
    # the agent moves away from where the debris will be: the miss grows
    assert a @ (r + v * t_star) <= 0.0


def test_impulsive_holds_the_burn_for_ceil_t_star_over_dt():
    # ECI commands: the held burn is the same action vector at every step
    params = make_params({"env": {"max_steps": 40}, "physics": {"thrust_frame": "eci"},
                          "training": {"ppo": {"encounter_plane": False}}})
    bp = encounter(params, *HEAD_ON)
    core = BatchedCore(params, 1, "eval", capacity=1)
    core.load([0], [bp])
    _, t_star, _, _ = core.geometry()
    expected = int(np.ceil(t_star[0, 0] / core.ctrl_s))
    assert expected in (20, 21)  # TCA 200 s; the straight-line t* is a touch off
    _, log = run(params, ImpulsiveController(params), [bp], record=True)
    burning = [np.any(a[0] != 0) for _, a in log]
    first = burning.index(True)
    assert first == 0
    n = int(np.argmin(burning[first:])) if not all(burning[first:]) else len(burning) - first
    assert n == expected  # then the planner re-evaluates: the debris has passed, it coasts
    assert not any(burning[first + n:])
    held = np.array([a[0] for _, a in log[first:first + n]])
    np.testing.assert_array_equal(held, np.repeat(held[:1], n, axis=0))


def test_impulsive_reset_clears_the_held_burn(params):
    ctrl = ImpulsiveController(params)
    core = BatchedCore(params, 2, "eval")
    threat = encounter(params, *HEAD_ON)
    core.load([0, 1], [threat, threat])
    ctrl.reset(core, [0, 1])
    assert np.all(ctrl.act(core) != 0)
    # slot 1 gets an episode with only a receding object: after reset it must coast
    calm = threat.replace(debris_r_m=threat.agent_r_m + np.array([[0.0, -50_000.0, 0.0]]),
                          debris_v_mps=threat.agent_v_mps + np.array([[0.0, -100.0, 0.0]]))
    core.load([1], [calm])
    ctrl.reset(core, [1])
    a = ctrl.act(core)
    assert np.any(a[0] != 0) and np.all(a[1] == 0)


@pytest.mark.parametrize("direction", [-T_HAT, R_HAT, N_HAT], ids=["head_on", "radial", "cross"])
def test_rule_based_avoids_slow_encounters(params, direction):
    """The paper's rule pushes along the line of sight (u and v_hat both point from the debris
    to the agent), so it escapes by outrunning the debris: possible while v^2 < 2 a d, i.e.
    for closing speeds below ~2 a TCA (~50 m/s here)."""
    bp = encounter(params, direction, 40.0, 200.0)
    core, _ = run(params, make_controller("no_action", params), [bp])
    assert collided(core)[0]
    core, _ = run(params, RuleBasedController(params), [bp])
    assert not collided(core)[0]


def test_rule_based_cannot_outrun_a_fast_head_on(params):
    """Characterisation of the paper's baseline (79% collisions in its Table 1): against a
    lone 500 m/s head-on threat the line-of-sight thrust has almost no lateral component."""
    bp = encounter(params, *HEAD_ON)
    core, log = run(params, RuleBasedController(params), [bp], record=True)
    assert any(np.any(a != 0) for _, a in log)
    assert collided(core)[0]


# --------------------------------------------------------------------------- (b) crossing
@pytest.mark.parametrize("direction", [R_HAT, N_HAT], ids=["radial", "cross_track"])
def test_crossing_no_action_collides_impulsive_avoids(params, direction):
    bp = encounter(params, direction, 100.0, 200.0, miss_rtn=np.cross(direction, T_HAT) * 20.0)
    core, _ = run(params, make_controller("no_action", params), [bp])
    assert collided(core)[0]
    core, _ = run(params, make_controller("impulsive", params), [bp])
    assert not collided(core)[0]
    # the burn widens the 20 m miss to ~d_req = 2 r_eff (a wrong sign would leave ~80 m)
    d_req = params.controllers.impulsive.clearance_factor * bp.r_eff_m
    assert 0.9 * d_req < core.d_min_ep[0] < 1.2 * d_req


def hand_rule_based(core, cfg, e=0):
    """The paper's formula, written out per debris with scalar Python math."""
    best, best_i = -1.0, None
    for i in range(core.N):
        if not core.mask[e, i]:
            continue
        r = core.debris_r[e, i] - core.agent_r[e]
        v = core.debris_v[e, i] - core.agent_v[e]
        d = float(np.sqrt(r @ r))
        tau = -(r @ v) / (v @ v)
        if tau <= 0:
            continue  # receding: rho = 0
        x = (cfg.alpha_d * core.r_eff[e] / d
             + cfg.alpha_tau * (cfg.tau_crit_s - tau) / cfg.tau_crit_s)
        rho = 1.0 / (1.0 + np.exp(-x))
        if rho > best:
            best, best_i = rho, (i, r, v, d, tau)
    if best_i is None:
        return np.zeros(3), False
    i, r, v, d, tau = best_i
    trigger = d < cfg.trigger_distance_factor * core.r_eff[e] or tau < cfg.tau_crit_s
    if not trigger:
        return np.zeros(3), False
    u = -r / d
    v_hat = v / np.sqrt(v @ v)
    return np.clip(best * (u + cfg.beta * v_hat), -1.0, 1.0), True


@pytest.mark.parametrize("direction", [R_HAT, N_HAT], ids=["radial", "cross_track"])
def test_rule_based_thrust_at_trigger_matches_formula(params, direction):
    cfg = params.controllers.rule_based
    # TCA 300 s: tau starts above tau_crit = 240 s, so the rule coasts first
    bp = encounter(params, direction, 100.0, 300.0, miss_rtn=np.cross(direction, T_HAT) * 20.0)
    core, a = first_burn(params, RuleBasedController(params), bp)
    assert core.steps[0] >= 5
    expected, trig = hand_rule_based(core, cfg)
    assert trig
    _, t_star, _, _ = core.geometry()
    assert t_star[0, 0] < cfg.tau_crit_s <= t_star[0, 0] + core.ctrl_s + 1.0
    np.testing.assert_allclose(a, expected, rtol=0, atol=1e-9)
    assert np.linalg.norm(a) > 0.5  # rho > 1/2 once tau < tau_crit; |u + beta v_hat| ~ 1.35


@pytest.mark.parametrize("direction", [R_HAT, N_HAT], ids=["radial", "cross_track"])
def test_rule_based_avoids_slow_crossing(params, direction):
    bp = encounter(params, direction, 40.0, 200.0, miss_rtn=np.cross(direction, T_HAT) * 20.0)
    core, _ = run(params, RuleBasedController(params), [bp])
    assert not collided(core)[0]


def test_rule_based_ignores_padding_and_receding_objects(params):
    # one receding object 1 km away: rho = 0, no thrust; padding rows sit on the agent
    bp = encounter(params, *HEAD_ON)
    bp = bp.replace(debris_r_m=bp.agent_r_m + np.array([[0.0, 1000.0, 0.0]]),
                    debris_v_mps=bp.agent_v_mps + np.array([[0.0, 50.0, 0.0]]))
    for ctrl in (RuleBasedController(params), ImpulsiveController(params)):
        core, log = run(params, ctrl, [bp], capacity=5)
        assert all(np.all(a == 0) for _, a in log)
    # the same threat in a padded core gives the same actions as in a tight one
    bp = encounter(params, *HEAD_ON)
    for ctrl in (RuleBasedController(params), ImpulsiveController(params)):
        _, tight = run(params, ctrl, [bp], capacity=1, record=True)
        _, padded = run(params, ctrl, [bp], capacity=7, record=True)
        np.testing.assert_array_equal(np.array([a for _, a in tight]),
                                      np.array([a for _, a in padded]))


def test_rtn_thrust_frame_is_the_same_physical_burn():
    p_eci = make_params({"env": {"max_steps": 40}, "physics": {"thrust_frame": "eci"},
                         "training": {"ppo": {"encounter_plane": False}}})
    p_rtn = make_params({"env": {"max_steps": 40}, "physics": {"thrust_frame": "rtn"}})
    bp = encounter(p_eci, R_HAT, 100.0, 300.0, miss_rtn=(0.0, 0.0, 20.0))
    for cls in (RuleBasedController, ImpulsiveController):
        core_e, a_e = first_burn(p_eci, cls(p_eci), bp)
        core_r, a_r = first_burn(p_rtn, cls(p_rtn), bp)
        assert core_e.steps[0] == core_r.steps[0]
        basis = D.rtn_basis(core_r.agent_r, core_r.agent_v)[0]
        np.testing.assert_allclose(basis.T @ a_r, a_e, atol=1e-12)
    # and each still avoids what it avoids in ECI
    for ctrl, bp in ((ImpulsiveController(p_rtn), encounter(p_rtn, *HEAD_ON)),
                     (RuleBasedController(p_rtn), encounter(p_rtn, R_HAT, 40.0, 200.0))):
        core, _ = run(p_rtn, ctrl, [bp])
        assert not collided(core)[0]


# --------------------------------------------------------------------------- (c), (d) sample
@pytest.fixture(scope="module")
def eval_sample():
    p = make_params({"env": {"max_steps": 30}, "physics": {"thrust_frame": "eci"},
                     "training": {"ppo": {"encounter_plane": False}}})
    return p, ScenarioGenerator(p).build_split("eval", 50)


def test_baselines_change_outcomes_on_the_paper_test_scenario(eval_sample):
    p, bps = eval_sample
    base, _ = run(p, make_controller("no_action", p), bps)
    assert collided(base).mean() > 0.9  # the paper's no-action collides every time
    for name in ("rule_based", "impulsive"):
        core, log = run(p, make_controller(name, p), bps, record=True)  # (d) checked in run()
        changed = core.outcome != base.outcome
        assert changed.sum() >= 1, name
        assert collided(core).sum() < collided(base).sum(), name
        acts = np.concatenate([a[act] for act, a in log])
        assert np.isfinite(acts).all() and np.abs(acts).max() <= 1.0
        assert np.abs(acts).max() > 0


# --------------------------------------------------------------------------- (e) registry, SB3
def test_make_controller_names_and_unknown(params):
    for name in ("no_action", "rule_based", "impulsive"):
        assert make_controller(name, params).name == name
    assert set(CONTROLLER_NAMES) >= {"no_action", "rule_based", "impulsive", "ppo", "dqn",
                                     "optimal"}
    with pytest.raises(ValueError, match="unknown controller 'mpc'.*rule_based.*impulsive"):
        make_controller("mpc", params)


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_sb3_policy_missing_model(params, tmp_path, algo):
    with pytest.raises(FileNotFoundError, match=f"dvc repro train_{algo}"):
        SB3Policy(params, tmp_path / "nope.zip", algo=algo)
    with pytest.raises(FileNotFoundError, match=f"train_{algo}"):
        make_controller(algo, params, model_path=tmp_path / "nope.zip")


def test_dqn_action_table():
    t = dqn_action_table(0.5)
    assert t.shape == (7, 3)
    np.testing.assert_array_equal(t[0], 0.0)
    np.testing.assert_array_equal(t[1:], np.array([[0.5, 0, 0], [-0.5, 0, 0], [0, 0.5, 0],
                                                   [0, -0.5, 0], [0, 0, 0.5], [0, 0, -0.5]]))


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_sb3_policy_acts_deterministically_on_the_observation(params, tmp_path, algo):
    import gymnasium as gym
    from gymnasium import spaces
    from stable_baselines3 import DQN, PPO

    from satavoid.env.observation import CLIP, obs_dim, observe

    class Stub(gym.Env):
        observation_space = spaces.Box(-CLIP, CLIP, shape=(obs_dim(params),), dtype=np.float32)
        action_space = (spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32) if algo == "ppo"
                        else spaces.Discrete(7))

        def reset(self, *, seed=None, options=None):
            return np.zeros(self.observation_space.shape, np.float32), {}

        def step(self, action):
            return np.zeros(self.observation_space.shape, np.float32), 0.0, True, False, {}

    if algo == "ppo":
        from satavoid.controllers.policies import DeadbandPolicy
        from satavoid.env.action import PPO_HEAD_KWARGS

        c = params.training.ppo
        model = PPO(DeadbandPolicy, Stub(), n_steps=8, batch_size=8, seed=0, device="cpu",
                    policy_kwargs={k: getattr(c, k) for k in PPO_HEAD_KWARGS})
    else:
        model = DQN("MlpPolicy", Stub(), learning_starts=0, buffer_size=100, seed=0,
                    device="cpu")
    path = save_model(model, tmp_path / "model.zip", params, algo)
    pol = make_controller(algo, params, model_path=path)
    assert pol.name == algo
    bps = [encounter(params, *HEAD_ON), encounter(params, R_HAT, 100.0, 200.0)]
    core = BatchedCore(params, 2, "eval", capacity=1)
    core.load([0, 1], bps)
    pol.reset(core, [0, 1])
    a = pol.act(core)
    assert a.shape == (2, 3) and np.isfinite(a).all() and (np.abs(a) <= 1).all()
    ref, _ = model.predict(observe(core), deterministic=True)
    if algo == "dqn":
        ref = dqn_action_table(params.training.dqn.a0)[ref]
    else:  # the PPO head: the model's predict applied deadband, gate and authority itself
        mean = model.policy.get_distribution(model.policy.obs_to_tensor(observe(core))[0])
        raw = np.clip(mean.mode().detach().numpy(), -1, 1)
        c = params.training.ppo
        np.testing.assert_array_equal(ref, action_head_of(raw, observe(core), c.action_deadband,
                                                          c.threat_gate, c.action_scale))
    np.testing.assert_allclose(a, np.clip(ref, -1, 1))
    np.testing.assert_array_equal(pol.act(core), a)
