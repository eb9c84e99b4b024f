"""The operational GEO conjunction profile: params, CDM sequence, min-norm burn, controllers,
nonlinear outcome check, determinism (docs/operational.md)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from satavoid.config import ConfigError, Params, parse_params
from satavoid.operational import scenario as S
from satavoid.operational.burns import min_norm_burn
from satavoid.operational.controllers import cutoff_index
from satavoid.operational.evaluate import evaluate_chunk, fly, metrics
from satavoid.risk.pc import pc_foster

CFG = Params().operational
N = 300


@pytest.fixture(scope="module")
def ev():
    return S.generate(CFG, np.arange(N))


@pytest.fixture(scope="module")
def rec(ev):
    return evaluate_chunk(ev, CFG)


# ------------------------------------------------------------------ params
@pytest.mark.parametrize("over, key", [
    ({"thruster": "ion"}, "operational.thruster"),
    ({"rule_cutoff_h": 200.0}, "operational.rule_cutoff_h"),
    ({"cdm_interval_h": 10.0}, "operational.cdm_interval_h"),
    ({"pc_target": 1e-3}, "operational.pc_target"),
    ({"hbr_m": -1.0}, "operational.hbr_m"),
    ({"v_rel_min_mps": 0.5}, "operational.v_rel_min_mps"),
    ({"agent_sigma_floor_rtn_m": [20.0, 5.0, 2.0]}, "operational.agent_sigma_floor_rtn_m"),
])
def test_bad_operational_params_name_the_key(over, key):
    with pytest.raises(ConfigError) as e:
        parse_params({"operational": over})
    assert key in str(e.value)
    if "thruster" in over:
        assert "chemical" in str(e.value) and "electric" in str(e.value)


def test_electric_thruster_selectable_by_name():
    p = parse_params({"operational": {"thruster": "electric"}})
    assert p.operational.thrusters["electric"].thrust_n == 0.165


# ------------------------------------------------------------------ CDM sequence
def test_covariance_shrinks_monotonically(ev):
    for c in (ev.cov_agent, ev.cov_threat[:, 0]):
        tr = np.trace(c, axis1=-2, axis2=-1)
        assert (np.diff(tr, axis=1) < 0).all()
        ev_ = np.linalg.eigvalsh(c)
        assert (np.diff(ev_, axis=1) < 1e-9).all()  # every RTN axis shrinks


def _maha(x, c):
    return np.einsum("...i,...ij,...j->...", x, np.linalg.inv(c), x)


def test_truth_spread_and_later_means_match_covariances(ev):
    # truth - first CDM mean ~ N(0, C_0): Mahalanobis^2 ~ chi2(3)
    for truth, mean, cov in ((ev.agent_r_tca, ev.mean_agent, ev.cov_agent),
                             (ev.threat_r_tca[:, 0], ev.mean_threat[:, 0], ev.cov_threat[:, 0])):
        d0 = _maha(truth - mean[:, 0], cov[:, 0])
        assert stats.kstest(d0, "chi2", args=(3,)).pvalue > 1e-3
        dk = _maha(mean[:, 1:] - truth[:, None], cov[:, 1:]).ravel()
        assert stats.kstest(dk, "chi2", args=(3,)).pvalue > 1e-3
        assert abs(dk.mean() - 3.0) < 0.1


def test_first_cdm_pc_spreads_over_1e7_to_1e2(ev):
    pc0 = ev.pc[:, 0]
    assert pc0.min() < 1e-7 and pc0.max() > 1e-2
    # both "should manoeuvre" and "should not" events, all decades in between
    hist = np.histogram(np.log10(np.maximum(pc0, 1e-300)), bins=np.arange(-7, -1))[0]
    assert (hist > 0).all()


# ------------------------------------------------------------------ min-norm burn
def test_min_norm_burn_against_brute_force(ev):
    k = 10
    rows = np.flatnonzero(ev.pc[:, k] > 1e-4)[:3]
    assert len(rows) >= 2
    target = 1e-5
    b = min_norm_burn(ev.r_rel[rows, 0, k], ev.v_rel[rows, 0], ev.stm_rv[rows, k],
                      cov_m2=ev.cov[rows, 0, k], hbr_m=20.0, pc_target=target)
    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((4000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    for i, e in enumerate(rows):
        g, c, r, v = ev.stm_rv[e, k], ev.cov[e, 0, k], ev.r_rel[e, 0, k], ev.v_rel[e, 0]
        after = pc_foster(r - g @ b.dv_mps[i], v, c, 20.0)
        assert after <= target and after > 0.99 * target
        lo, hi = np.zeros(len(dirs)), np.full(len(dirs), 1.0)
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            bad = pc_foster(r - (mid[:, None] * dirs) @ g.T, v, c, 20.0) > target
            lo, hi = np.where(bad, mid, lo), np.where(bad, hi, mid)
        brute = hi.min()
        s = np.linalg.norm(b.dv_mps[i])
        assert s <= brute * (1 + 1e-6)
        assert s >= brute * (1 - 0.01)


# ------------------------------------------------------------------ linear vs nonlinear
def test_stm_miss_change_matches_nonlinear_propagation(ev):
    sub = np.arange(6)
    from satavoid.operational.evaluate import _subset

    e = _subset(ev, sub)
    dv = np.zeros((len(sub), ev.tl.n_cdm, 3))
    rng = np.random.default_rng(1)
    d = rng.standard_normal((len(sub), 3))
    dv[:, 0] = 0.01 * d / np.linalg.norm(d, axis=1)[:, None]  # 1 cm/s, 7 days ahead
    base = fly(e, np.zeros_like(dv), CFG)
    o = fly(e, dv, CFG)
    lin = np.einsum("nij,nj->ni", e.stm_rv[:, 0], dv[:, 0])
    non = o["r_tca"] - base["r_tca"]
    err = np.linalg.norm(non - lin, axis=1)
    size = np.linalg.norm(lin, axis=1)
    assert (size > 100.0).all()  # km-scale shifts: 1 cm/s over a week at GEO
    print("[measured] STM vs nonlinear, 1 cm/s 7 d ahead: shift", size.round(1),
          "m, error", err.round(3), "m")
    assert (err < 0.01 * size + 1.0).all()


# ------------------------------------------------------------------ controllers
def test_no_action_never_manoeuvres_and_keeps_final_cdm_pc(ev, rec):
    r = rec["no_action"]
    assert (r["manoeuvres"] == 0).all() and (r["dv_mps"] == 0).all()
    np.testing.assert_array_equal(r["pc_final"], ev.pc[:, -1])
    assert not r["box_violation"].any()


def test_rule_manoeuvres_exactly_above_threshold_and_reaches_target(ev, rec):
    r = rec["rule_based"]
    k = cutoff_index(ev.tl.t_cdm_s, ev.tl.t_tca_s, CFG.rule_cutoff_h)
    assert ev.tl.t_tca_s - ev.tl.t_cdm_s[k] == 24 * 3600.0
    want = ev.pc[:, k] > CFG.pc_threshold
    assert want.sum() >= 5
    np.testing.assert_array_equal(r["manoeuvres"] > 0, want)
    dv = r["dv_rows"]
    assert (np.linalg.norm(dv, axis=-1)[:, np.arange(ev.tl.n_cdm) != k] == 0).all()
    rows = np.flatnonzero(want)
    after = pc_foster(ev.r_rel[rows, 0, k] - np.einsum("nij,nj->ni", ev.stm_rv[rows, k],
                                                        dv[rows, k]),
                      ev.v_rel[rows, 0], ev.cov[rows, 0, k], CFG.hbr_m)
    assert (after < CFG.pc_target).all()
    np.testing.assert_allclose(r["lead_time_h"][rows], 24.0)


def test_oracle_is_a_lower_bound_and_reaches_target(ev, rec):
    o, r = rec["optimal"], rec["rule_based"]
    need = ev.pc[:, -1] > CFG.pc_target
    np.testing.assert_array_equal(o["manoeuvres"] > 0, need)
    assert (o["pc_final"] < CFG.pc_target).all()  # the flown (nonlinear) trajectory
    both = (o["manoeuvres"] > 0) & (r["manoeuvres"] > 0) & (r["pc_final"] < CFG.pc_target)
    assert both.sum() >= 2
    assert (o["dv_mps"][both] <= r["dv_mps"][both] * (1 + 1e-3)).all()


def test_metrics_have_intervals(rec):
    m = metrics({k: {f: v for f, v in d.items() if f != "dv_rows"} for k, d in rec.items()},
                CFG)
    assert set(m) == {"no_action", "rule_based", "rule_final_cdm", "impulsive", "optimal"}
    c = m["no_action"]["missed_events"]
    assert c["ci95"][0] <= c["rate"] <= c["ci95"][1]
    assert m["optimal"]["dv_ratio_to_oracle"]["ratio"] == pytest.approx(1.0)


def test_a_controllers_ratio_interval_does_not_depend_on_the_others(rec):
    """The delta-v / oracle bootstrap is paired: evaluating fewer controllers, or the same
    ones in another order, leaves every controller's interval exactly as it was (a shared
    generator drawn in turn once moved PPO's interval when a controller was added)."""
    r = {k: {f: v for f, v in d.items() if f != "dv_rows"} for k, d in rec.items()}
    full = metrics(r, CFG)
    assert full["rule_based"]["dv_ratio_to_oracle"]["ci95"][0] > 1.0  # a real interval
    for names in (["optimal", "rule_based"], ["impulsive", "rule_based", "optimal"],
                  list(reversed(list(r)))):
        part = metrics({k: r[k] for k in names}, CFG)
        for k in names:
            assert part[k]["dv_ratio_to_oracle"] == full[k]["dv_ratio_to_oracle"], (names, k)
    short = {k: {f: v[:-1] for f, v in d.items()} for k, d in r.items()}
    short["optimal"] = r["optimal"]
    with pytest.raises(ValueError, match="'no_action' has"):
        metrics(short, CFG)


# ------------------------------------------------------------------ determinism
def test_determinism_and_chunk_independence(ev):
    a = S.generate(CFG, np.arange(5, 9))
    for name in ("mean_agent", "mean_threat", "pc", "stm_rv", "threat_r_win"):
        x = getattr(a, name)
        y = getattr(ev, name)
        y = y[:, 5:9] if name == "threat_r_win" else y[5:9]
        np.testing.assert_array_equal(x, y)


def test_fly_leaves_the_events_unchanged(ev):
    """Flying from the final CDM (no burn: k0 = K - 1) twice gives the same result and does
    not move the events' CDM states (it once advanced a view of them in place)."""
    e = S.generate(CFG, np.arange(4))  # the generator's own layout (a _subset copies)
    before_r, before_v = e.agent_r_cdm.copy(), e.agent_v_cdm.copy()
    zero = np.zeros((4, ev.tl.n_cdm, 3))
    a, b = fly(e, zero, CFG), fly(e, zero, CFG)
    np.testing.assert_array_equal(a["r_tca"], b["r_tca"])
    np.testing.assert_array_equal(e.agent_r_cdm, before_r)
    np.testing.assert_array_equal(e.agent_v_cdm, before_v)
