"""The optimal-maneuver controller (controllers/optimal.py, docs/optimal.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from satavoid.controllers import make_controller
from satavoid.controllers.optimal import (
    OptimalController,
    burn_schedule,
    min_dv,
    single_threat_min_dv,
)
from satavoid.env.core import COLLISION, BatchedCore
from satavoid.evaluation.bound import dv_bounds
from satavoid.scenario.generator import ScenarioGenerator
from tests.conftest import make_params

D_REQ = 60.0


def run(params, bps, ctrl=None):
    ctrl = ctrl or OptimalController(params)
    B = len(bps)
    core = BatchedCore(params, B, "eval", capacity=max(bp.n_debris for bp in bps))
    core.load(np.arange(B), bps)
    ctrl.reset(core, np.arange(B))
    actions = []
    while core.active.any():
        a = ctrl.act(core)
        actions.append(a)
        core.step(a)
    return core, np.array(actions)


@pytest.fixture(scope="module")
def params():
    return make_params({"env": {"max_steps": 40}, "physics": {"thrust_frame": "eci"},
                        "training": {"ppo": {"encounter_plane": False}}})


@pytest.fixture(scope="module")
def eval_bps(params):
    return ScenarioGenerator(params).build_split("eval", 100)


# ----------------------------------------------------------------------------- solver
def test_single_threat_free_space_closed_form():
    t = 200.0
    w = np.array([[0.0, 0.0, 100.0]] * 3)
    M = np.repeat(t * np.eye(3)[None], 3, axis=0)
    b = np.array([[12.0, -9.0, 0.0], [0.0, 0.0, 0.0], [70.0, 0.0, 0.0]])
    dv = single_threat_min_dv(b, w, M, D_REQ)
    # offset along the existing miss: (d - |b|) / t along b / |b|
    np.testing.assert_allclose(dv[0], (60.0 - 15.0) / t * b[0] / 15.0, atol=1e-12)
    # head-on: any direction in the encounter plane, |dv| = d / t, normal to w
    assert np.linalg.norm(dv[1]) == pytest.approx(0.3, rel=1e-12)
    assert abs(dv[1, 2]) < 1e-12
    assert (dv[2] == 0.0).all()  # already clear


def test_single_threat_anisotropic_uses_the_cheap_axis():
    # the encounter plane is x-y; moving along y is 4x cheaper than along x
    M = np.diag([50.0, 200.0, 200.0])[None]
    dv = single_threat_min_dv(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), M, D_REQ)
    np.testing.assert_allclose(np.abs(dv[0]), [0.0, 0.3, 0.0], atol=1e-9)


def test_two_threats_hand_computed():
    # threats on either side along x: pushing along x clears one and hits the other;
    # the optimum moves along y: |(+-10, t dv)| = d -> |dv| = sqrt(d^2 - 10^2) / t
    t = 200.0
    M = np.repeat(t * np.eye(3)[None], 2, axis=0)
    w = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    b = np.array([[10.0, 0.0, 0.0], [-10.0, 0.0, 0.0]])
    dv = min_dv(b, w, M, D_REQ)
    assert np.linalg.norm(dv) == pytest.approx(math.sqrt(60.0**2 - 100.0) / t, rel=1e-6)
    assert abs(dv[0]) < 1e-6
    # one threat dominating: its single-threat optimum clears the other and is returned
    b2 = np.array([[0.0, 5.0, 0.0], [0.0, 200.0, 0.0]])
    np.testing.assert_allclose(min_dv(b2, w, M, D_REQ), [0.0, 55.0 / t, 0.0], atol=1e-12)


def test_burn_schedule_fewest_steps_at_max_thrust():
    u, s = burn_schedule(np.array([0.0, 0.0, 3.2]), 1.5)
    np.testing.assert_allclose(u, [0, 0, 1])
    np.testing.assert_allclose(s, [1.5, 1.5, 0.2])
    # diagonal: the env clips each axis to [-1, 1], so a step gives up to 1.5 sqrt(3) m/s
    u, s = burn_schedule(np.array([1.0, 1.0, 1.0]) * 2.0, 1.5)
    assert len(s) == 2 and s[0] == pytest.approx(1.5 * math.sqrt(3))
    assert s.sum() == pytest.approx(2.0 * math.sqrt(3))
    assert burn_schedule(np.zeros(3), 1.5)[1].size == 0


# ----------------------------------------------------------------------------- episodes
def test_optimal_clears_100_eval_episodes_above_the_bound(params, eval_bps):
    core, actions = run(params, eval_bps)
    bounds = dv_bounds(params, eval_bps)
    ok = core.outcome != COLLISION
    assert ok.all(), np.nonzero(~ok)[0]
    assert (core.d_min_ep >= core.r_eff).all()
    # the plan flies as planned: closest approach = clearance_factor * r_eff to 1e-5
    cf = params.controllers.optimal.clearance_factor
    np.testing.assert_allclose(core.d_min_ep / (cf * core.r_eff), 1.0, atol=1e-5)
    assert (core.dv_cum[ok] >= bounds[ok]).all()  # never below the provable bound
    eff = float(np.mean(bounds[ok] / core.dv_cum[ok]))
    print(f"[measured] optimal on 100 eval episodes: dv {core.dv_cum.mean():.4f} m/s, bound "
          f"{bounds.mean():.4f} m/s, efficiency {eff:.4f}, "
          f"min distance / r_eff {np.min(core.d_min_ep / core.r_eff):.5f}")
    assert eff >= 0.5
    assert eff >= 0.9  # measured ~0.97: the only slack is the held burn's shorter lever arm
    # one burn step (dv < 1.5 m/s at 0.15 m/s^2), then coasting
    assert np.abs(actions).max() <= 1.0
    burning = np.linalg.norm(actions, axis=-1) > 0
    assert burning[0].all() and not burning[1:].any()


def test_rtn_thrust_frame_flies_the_same_burn(eval_bps):
    bps = eval_bps[:15]
    eci = make_params({"env": {"max_steps": 30}, "physics": {"thrust_frame": "eci"},
                       "training": {"ppo": {"encounter_plane": False}}})
    rtn = make_params({"env": {"max_steps": 30}, "physics": {"thrust_frame": "rtn"}})
    c1, _ = run(eci, bps)
    c2, _ = run(rtn, bps)
    assert (c2.outcome != COLLISION).all()
    np.testing.assert_allclose(c2.dv_cum, c1.dv_cum, rtol=1e-9)
    np.testing.assert_allclose(c2.agent_r, c1.agent_r, atol=1e-6)


def test_several_threats_and_multi_step_burns():
    p = make_params({
        "env": {"max_steps": 60},
        "physics": {"max_thrust_mps2": 0.01, "thrust_frame": "eci"},  # burns of 2-6 steps
        "training": {"ppo": {"encounter_plane": False}},
        "scenario": {"collision": {"n_threats": [2, 3], "ttc_steps": [25, 50]}},
    })
    bps = ScenarioGenerator(p).build_split("eval", 20)
    core, actions = run(p, bps)
    bounds = dv_bounds(p, bps)
    ok = core.outcome != COLLISION
    assert ok.all()
    assert (core.dv_cum >= bounds).all()
    steps = (np.linalg.norm(actions, axis=-1) > 0).sum(axis=0)
    assert steps.max() > 1  # spread over several control steps at max thrust
    full = np.isclose(np.abs(actions).max(axis=-1), 1.0)
    # every burn step but the last of each episode is at full thrust
    for b in range(len(bps)):
        k = steps[b]
        assert full[:k - 1, b].all()
    print(f"[measured] 2-3 threats, 0.01 m/s^2: efficiency "
          f"{np.mean(bounds / core.dv_cum):.3f}, burn steps {steps.min()}..{steps.max()}")


def test_replan_catches_an_object_missing_from_the_threat_list(eval_bps):
    hidden = [bp.replace(threat_index=np.zeros(0, np.int64), threat_tca_s=np.zeros(0),
                         threat_miss_m=np.zeros((0, 3)), threat_rel_speed_mps=np.zeros(0))
              for bp in eval_bps[:10]]
    p = make_params({"env": {"max_steps": 30}, "physics": {"thrust_frame": "eci"},
                     "training": {"ppo": {"encounter_plane": False}}})
    core, _ = run(p, hidden)
    assert (core.outcome == COLLISION).all()  # coasts: nothing is listed as a threat
    p = make_params({"env": {"max_steps": 30}, "controllers": {"optimal": {"replan": True}}})
    core, _ = run(p, hidden)
    assert (core.outcome != COLLISION).all()


def test_registry_and_partial_reset(params, eval_bps):
    ctrl = make_controller("optimal", params)
    assert isinstance(ctrl, OptimalController) and ctrl.name == "optimal"
    bps = eval_bps[:4]
    core = BatchedCore(params, 4, "eval", capacity=max(bp.n_debris for bp in bps))
    core.load(np.arange(4), bps)
    ctrl.reset(core, np.arange(4))
    first = ctrl.act(core)
    core.step(first)
    core.load([2], [bps[2]])  # slot 2 starts over; the others are mid-episode (coasting)
    ctrl.reset(core, [2])
    a = ctrl.act(core)
    np.testing.assert_allclose(a[2], first[2])
    assert (a[[0, 1, 3]] == 0).all()


def test_multi_step_burns_in_the_rtn_frame_stay_unclipped_and_clear():
    p = make_params({
        "env": {"max_steps": 60},
        "physics": {"max_thrust_mps2": 0.01, "thrust_frame": "rtn"},
        "scenario": {"collision": {"n_threats": [2, 3], "ttc_steps": [25, 50]}},
    })
    bps = ScenarioGenerator(p).build_split("eval", 20)
    core, actions = run(p, bps)
    assert (core.outcome != COLLISION).all()
    assert (core.dv_cum >= dv_bounds(p, bps)).all()
    assert np.linalg.norm(actions, axis=-1).max() <= 1.0 + 1e-12  # inside the ball: no clip
    assert ((np.linalg.norm(actions, axis=-1) > 0).sum(axis=0)).max() > 1
