"""env.knowledge and the evaluation's collision probability (satavoid.env.knowledge,
satavoid.evaluation.risk_eval): estimates drawn from the covariances, the truth judges,
perfect knowledge changes nothing, and the Pc of what was flown."""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.controllers import make_controller
from satavoid.env.core import BatchedCore
from satavoid.env.knowledge import class_covariance, estimate_errors
from satavoid.env.observation import observe
from satavoid.evaluation.risk_eval import pc_initial, threat_encounters
from satavoid.evaluation.runner import run_controller
from satavoid.risk.pc import pc_foster
from satavoid.scenario.generator import ScenarioGenerator
from tests.conftest import make_params

SMALL = {"env": {"max_steps": 40}, "scenario": {"n_debris": [3, 6]}}


@pytest.fixture(scope="module")
def params():
    return make_params(SMALL)


@pytest.fixture(scope="module")
def estimated():
    return make_params({**SMALL, "env": {**SMALL["env"], "knowledge": "estimated"}})


@pytest.fixture(scope="module")
def blueprints(params):
    return ScenarioGenerator(params).build_split("eval", 12)


def _core(params, bps, **kw):
    core = BatchedCore(params, len(bps), "eval", capacity=max(b.n_debris for b in bps), **kw)
    core.load(np.arange(len(bps)), bps)
    return core


def test_perfect_knowledge_shows_the_truth(params, blueprints):
    core = _core(params, blueprints, track_risk=True)
    assert core.est_offset is None
    assert core.geometry_full() is core.truth_geometry_full()
    np.testing.assert_array_equal(core.observed_debris_r, core.debris_r)


def test_estimates_differ_but_the_truth_judges(params, estimated, blueprints):
    """The same no-action episodes in both modes: the physics (collisions, distances,
    rewards) is identical, what the controller would observe is not."""
    a, b = _core(params, blueprints), _core(estimated, blueprints)
    assert not np.array_equal(observe(a), observe(b))
    zero = np.zeros((len(blueprints), 3))
    while a.active.any():
        ra, rb = a.step(zero), b.step(zero)
        np.testing.assert_array_equal(ra.d_min_m, rb.d_min_m)
        np.testing.assert_array_equal(ra.reward, rb.reward)
        np.testing.assert_array_equal(ra.outcome, rb.outcome)
    np.testing.assert_array_equal(a.outcome, b.outcome)


def test_estimates_replay_bit_for_bit(estimated, blueprints):
    a, b = _core(estimated, blueprints), _core(estimated, blueprints[::-1])
    np.testing.assert_array_equal(a.est_offset, b.est_offset[::-1])
    for _ in range(3):
        a.step(np.zeros((len(blueprints), 3)))
    c = _core(estimated, blueprints)
    for _ in range(3):
        c.step(np.zeros((len(blueprints), 3)))
    np.testing.assert_array_equal(a.est_offset, c.est_offset)


def test_estimate_errors_are_distributed_as_the_covariance(params, blueprints):
    """2,000 blueprints' draws for one object have the sample covariance of its class."""
    bp = blueprints[0]
    cov0, _ = class_covariance(params, params.risk.debris_class, bp.debris_r_m[:1],
                               bp.debris_v_mps[:1])
    draws = np.array([estimate_errors(bp.replace(index=i), cov0)[0] for i in range(2000)])
    sample = np.cov(draws.T)
    sig = np.sqrt(np.diag(cov0[0]))
    corr_err = (sample - cov0[0]) / np.outer(sig, sig)
    assert np.abs(corr_err).max() < 5 * np.sqrt(2 / 2000), corr_err  # ~5 standard errors
    assert np.abs(draws.mean(axis=0) / sig).max() < 5 / np.sqrt(2000)


def test_estimate_error_is_carried_by_the_stm(estimated, blueprints):
    core = _core(estimated, blueprints[:2])
    kn = core.knowledge
    u = kn.unc[0]
    n = blueprints[0].n_debris
    e0 = estimate_errors(blueprints[0], u.cov0_debris)
    np.testing.assert_allclose(kn.delta[0, 0, :n], e0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(kn.delta[0, 5, :n], np.einsum("nij,nj->ni", u.phi_debris[5], e0),
                               rtol=1e-12)
    # at a node time the interpolated offset is the node's
    t = np.full(2, u.t_nodes_s[5])
    np.testing.assert_allclose(kn.offsets(t)[0, :n], kn.delta[0, 5, :n], rtol=1e-12)


def test_rule_based_reacts_to_estimates(params, estimated, blueprints):
    """A controller driven by what it knows flies differently with estimates."""
    da = run_controller(params, make_controller("rule_based", params), blueprints, risk=False)
    db = run_controller(estimated, make_controller("rule_based", estimated), blueprints,
                        risk=False)
    assert not np.array_equal(da.delta_v_mps.to_numpy(), db.delta_v_mps.to_numpy())


# --------------------------------------------------------------------------- Pc
def test_no_action_flies_the_planned_conjunction(params, blueprints):
    """No action: the Pc of the flown trajectory is the planned one (pc_final = pc_initial),
    computed through two different paths (STM to the TCA vs the tracker's last sample)."""
    enc = threat_encounters(params, blueprints)
    assert len(enc) == sum(len(bp.threat_index) for bp in blueprints) > 0
    pc0 = pc_initial(enc, len(blueprints))
    df = run_controller(params, make_controller("no_action", params), blueprints,
                        pc_initial=pc0)
    ok = pc0 > 1e-12
    assert ok.any()
    np.testing.assert_allclose(df.pc_final.to_numpy()[ok], pc0[ok], rtol=2e-3)
    np.testing.assert_array_equal(df.pc_initial.to_numpy(), pc0)


def test_encounter_pc_is_the_planned_geometry(params, blueprints):
    """At the planned TCA the relative position is the blueprint's miss vector."""
    for e in threat_encounters(params, blueprints):
        bp = next(b for b in blueprints if b.blueprint_id == e.blueprint_id)
        np.testing.assert_allclose(e.r_debris_m - e.r_agent_m, bp.threat_miss_m[e.threat],
                                   atol=0.05)
        cov = e.cov_agent[:3, :3] + e.cov_debris[:3, :3]
        assert e.pc == pytest.approx(float(pc_foster(e.r_debris_m - e.r_agent_m,
                                                     e.v_debris_mps - e.v_agent_mps, cov,
                                                     e.hbr_m)), rel=1e-12)


def test_avoidance_lowers_the_flown_pc(params, blueprints):
    enc = threat_encounters(params, blueprints)
    pc0 = pc_initial(enc, len(blueprints))
    df = run_controller(params, make_controller("optimal", params), blueprints, pc_initial=pc0)
    assert (df.pc_final.to_numpy() < pc0).mean() >= 0.9
    assert np.isfinite(df.pc_final).all()


def test_uncertainty_grows_over_the_episode():
    """Over 10,000 s the Hill-frame sigmas the classes give at epoch grow (velocity error
    drifts into position), an along-track error stays along-track (it rides the orbit) and
    the covariance stays PSD."""
    from satavoid.risk.stm import covariance_to_rtn, propagate_with_stm

    p = make_params({"scenario": {"n_debris": [3, 6]}})  # 1,000 steps of 10 s
    bp = ScenarioGenerator(p).build_split("eval", 1)[0]
    core = _core(p, [bp], track_risk=True)
    u = core.knowledge.unc[0]
    tr = propagate_with_stm(bp.debris_r_m[:1], bp.debris_v_mps[:1], u.t_nodes_s, core.tables[0],
                            core.grid_s, core.fm, p.risk.stm_step_s)
    sig = [np.sqrt(np.diag(covariance_to_rtn(u.cov_debris[k, 0], tr.r_m[k, 0], tr.v_mps[k, 0],
                                              rotating=True)))
           for k in (0, len(u.t_nodes_s) - 1)]
    cls = p.risk.classes[p.risk.debris_class]
    np.testing.assert_allclose(sig[0][:3], cls.sigma_position_rtn_m, rtol=1e-9)
    assert sig[1][0] > 2 * sig[0][0]  # radial: from the radial and along-track velocity
    assert sig[1][1] > sig[0][1]  # along-track kept and growing (not turned into radial)
    for k in range(len(u.t_nodes_s)):
        c = u.cov_debris[k, 0]
        assert np.linalg.eigvalsh(c).min() > -1e-9 * np.trace(c)


# --------------------------------------------------------------------------- evaluate stage
def test_evaluate_writes_cdms_an_independent_reader_parses(tmp_path):
    """One CDM per threat of the eval split, KVN and XML; ccsds-ndm-py reads each, and the
    Pc recomputed from its fields equals the episodes' pc_initial; metrics carry the risk."""
    import json

    import pandas as pd

    from satavoid.evaluation import evaluate
    from satavoid.scenario.store import build_all
    from tests.test_risk_cdm import _pc_from_ndm

    ndm = pytest.importorskip("ccsds_ndm", reason="independent CDM reader ccsds-ndm-py")
    p = make_params({**SMALL, "scenario": {**SMALL["scenario"],
                                           "train": {"seed": 1, "episodes": 2},
                                           "validation": {"seed": 2, "episodes": 2},
                                           "eval": {"seed": 3, "episodes": 5}},
                     "evaluation": {"controllers": ["no_action", "optimal"]}}).with_root(tmp_path)
    build_all(p, progress=False)
    metrics = evaluate.run(p, log_mlflow=False, progress=False)
    cdm_dir = tmp_path / "data" / "cdm"
    eps = pd.read_parquet(tmp_path / "data" / "eval" / "episodes.parquet")
    no_action = eps[eps.controller == "no_action"].set_index("blueprint_id")
    kvn = sorted(cdm_dir.glob("*.kvn"))
    assert len(kvn) == len(sorted(cdm_dir.glob("*.xml"))) == 5  # one threat per episode
    for f in kvn + sorted(cdm_dir.glob("*.xml")):
        msg = ndm.Cdm.from_file(str(f))
        bp_id = f.stem.rsplit("-T", 1)[0]
        r_eff = p.scenario.r_eff_m
        pc, _ = _pc_from_ndm(msg, r_eff)
        want = no_action.loc[bp_id, "pc_initial"]
        assert pc == pytest.approx(want, rel=1e-9, abs=1e-300)
        assert msg.body.relative_metadata_data.collision_probability == pytest.approx(want,
                                                                                      rel=1e-12)
    m = json.loads((tmp_path / "reports" / "metrics.json").read_text())
    assert m["optimal"]["pc_final_mean"] < m["no_action"]["pc_final_mean"]
    assert m["no_action"]["residual_risk_sum"] == pytest.approx(no_action.pc_final.sum())
    assert metrics["no_action"]["pc_initial_mean"] == pytest.approx(no_action.pc_initial.mean())
    # the compact DVC metrics file: headline keys only, keyed by the profile
    from satavoid.evaluation.metrics import HEADLINE_KEYS

    head = json.loads((tmp_path / "reports" / "headline.json").read_text())
    assert list(head) == [p.profile] == ["paper"]
    assert set(head["paper"]) == {"no_action", "optimal"}
    for ctrl, vals in head["paper"].items():
        assert tuple(vals) == HEADLINE_KEYS
        assert all(vals[k] == m[ctrl][k] for k in HEADLINE_KEYS)
