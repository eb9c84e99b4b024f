"""1-3 threats per event in the operational profile (`operational.n_threats`, issue 17):
validation, the one-threat profile unchanged, the combined Pc, the controllers, the
nonlinear outcome check, the CDM output and the env with several threats."""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.config import ConfigError, parse_params
from satavoid.operational import env as OE
from satavoid.operational import scenario as S
from satavoid.operational.burns import combined_after, min_norm_burn
from satavoid.operational.cdm_out import cdm_name, write_event_cdms
from satavoid.operational.controllers import CdmSeries, cutoff_index, impulsive
from satavoid.operational.evaluate import _subset, evaluate_chunk, fly, metrics
from satavoid.risk.cdm import read_kvn
from satavoid.risk.pc import pc_foster

N1 = 40  # events of the one-threat reference
N = 200  # events of the [2, 3] profile
# the reward weights and the (v1) observation the reference numbers below were recorded
# with (the defaults then)
P1 = parse_params({"operational": {"chunk_events": N1, "env": {
    "risk_log10_floor": -5.0, "w_missed": 2.0, "w_dv_per_cmps": 1.0, "w_manoeuvre": 0.05,
    "w_collision": 100.0, "history_features": False, "w_unnecessary": 0.0,
    "late_start_fraction": 0.0}}})
P23 = parse_params({"operational": {"chunk_events": N, "n_threats": [2, 3]}})
CFG = P23.operational


@pytest.fixture(scope="module")
def ev():
    return S.generate(CFG, np.arange(N))


@pytest.fixture(scope="module")
def rec(ev):
    return evaluate_chunk(_subset(ev, np.arange(N)), CFG)


# ------------------------------------------------------------------ params
@pytest.mark.parametrize("bad", [[2, 1], [1, 4], [0, 1], [4, 4]])
def test_bad_n_threats_names_the_key(bad):
    with pytest.raises(ConfigError) as e:
        parse_params({"operational": {"n_threats": bad}})
    assert "operational.n_threats" in str(e.value)


def test_n_threats_default_and_accepted_ranges():
    assert tuple(parse_params({}).operational.n_threats) == (1, 1)
    for ok in ([1, 3], [2, 2], [3, 3]):
        assert list(parse_params({"operational": {"n_threats": ok}}).operational.n_threats) == ok


# ------------------------------------------------------------------ [1, 1] unchanged
# reference numbers computed with the one-threat code before n_threats existed (events
# 0..39 of the default stream, chunk 40; env: 40 episodes, seeded random burns)
REF_PC0 = [
    0.0022213854269912937,
    3.6099640305094717e-07,
    1.3987005124309644e-07,
    0.0006654702682432256,
]
REF_PCF = [1.2065071994198598e-171, 4.39318353388546e-310, 0.0, 1.113160921596039e-116]
REF = {  # controller: (sum dv_mps, sum pc_final, manoeuvres, min miss_true_m)
    "no_action": (0.0, 0.24172367067466818, 0, 16.862845438811497),
    "rule_based": (0.0008285561853235377, 0.001150982560023959, 3, 61.49731405070811),
    "impulsive": (0.009389840738855577, 8.741989903986228e-163, 24, 287.6429455157941),
    "optimal": (0.00022856991281002998, 2.7030701409648587e-05, 3, 49.46153238753007),
}
REF_OBS_SUM, REF_REW_SUM = 2377.7014692387343, -60.37135390522064


def test_one_threat_profile_reproduces_the_reference_numbers():
    cfg = P1.operational
    e = S.generate(cfg, np.arange(N1))
    assert e.n_slots == 1 and (e.n_threats == 1).all()
    # to the last bits: the recording machine and an AMD EPYC one differ by 1-2 ulp here
    np.testing.assert_allclose(e.pc[:4, 0], REF_PC0, rtol=1e-12, atol=0)
    np.testing.assert_allclose(e.pc[:4, -1], REF_PCF, rtol=1e-12, atol=1e-300)
    r = evaluate_chunk(e, cfg)
    # the burn solvers stop at a tolerance: a last-bit input difference moves their burns by
    # ~1e-12 relative (2.5e-12 measured on the AMD EPYC machine), so 1e-9 here
    for c, (dv, pcf, man, miss) in REF.items():
        assert r[c]["dv_mps"].sum() == pytest.approx(dv, rel=1e-9, abs=0)
        assert r[c]["pc_final"].sum() == pytest.approx(pcf, rel=1e-9)
        assert int(r[c]["manoeuvres"].sum()) == man
        assert r[c]["miss_true_m"].min() == pytest.approx(miss, rel=1e-9)
    core = OE.OperationalCore(P1, N1)
    core.load(np.arange(N1), OE.EventSource(cfg, cfg.seed).get(np.arange(N1)))
    rng = np.random.default_rng(7)
    a = rng.uniform(-1, 1, (N1, core.K, 3)) * (rng.random((N1, core.K, 1)) < 0.3)
    obs, rew = [core.observe()], []
    for k in range(core.K):
        rew.append(core.step(a[:, k]).reward)
        obs.append(core.observe())
    assert np.array(obs).astype(np.float64).sum() == pytest.approx(REF_OBS_SUM, rel=1e-12)
    assert np.array(rew).sum() == pytest.approx(REF_REW_SUM, rel=1e-12)


def test_threat_one_draws_do_not_depend_on_the_extra_threats(ev):
    one = S.generate(P1.operational, np.arange(12))
    many = _subset(ev, np.arange(12))
    for name in ("mean_agent", "cov_agent", "stm_rv", "agent_r_tca", "slot_lon_deg"):
        np.testing.assert_array_equal(getattr(one, name), getattr(many, name))
    for name in (
        "mean_threat",
        "cov_threat",
        "threat_r_tca",
        "threat_v_tca",
        "speed_mps",
        "pc_threat",
    ):
        np.testing.assert_array_equal(getattr(one, name)[:, 0], getattr(many, name)[:, 0])
    np.testing.assert_array_equal(one.threat_r_win[:, :, 0], many.threat_r_win[:, :, 0])
    # threats 2, 3 differ from threat 1 (independent streams)
    assert not np.allclose(many.speed_mps[:, 1], many.speed_mps[:, 0])


def test_one_threat_events_of_a_multi_threat_profile_match_the_one_threat_profile():
    p13 = parse_params({"operational": {"chunk_events": 30, "n_threats": [1, 3]}})
    e13 = S.generate(p13.operational, np.arange(30))
    e11 = S.generate(P1.operational, np.arange(30))
    rows = np.flatnonzero(e13.n_threats == 1)
    assert 3 <= len(rows) < 30
    r13 = evaluate_chunk(_subset(e13, rows), p13.operational)
    r11 = evaluate_chunk(_subset(e11, rows), P1.operational)
    for c in r11:
        for f in ("dv_mps", "pc_final", "miss_true_m", "lead_time_h", "fuel_kg"):
            np.testing.assert_array_equal(r13[c][f], r11[c][f])


# ------------------------------------------------------------------ events, combined Pc
def test_threat_counts_within_range_and_chunk_independent(ev):
    assert set(np.unique(ev.n_threats)) == {2, 3}
    assert ev.active.sum(axis=1).tolist() == ev.n_threats.tolist()
    assert (ev.pc_threat[~ev.active] == 0).all()
    again = S.generate(CFG, np.arange(50, 60))
    np.testing.assert_array_equal(again.n_threats, ev.n_threats[50:60])
    np.testing.assert_array_equal(again.pc_threat, ev.pc_threat[50:60])


def test_combined_pc_is_one_minus_the_product_and_bounds_every_threat(ev):
    pc, pt = ev.pc, ev.pc_threat
    assert (pc[:, None] >= pt).all()
    want = 1.0 - np.prod(1.0 - pt, axis=1)  # (cancels below ~1e-12: absolute tolerance)
    np.testing.assert_allclose(pc, want, rtol=1e-9, atol=1e-15)
    assert (pc <= pt.sum(axis=1) * (1 + 1e-12)).all()
    # a single threat's Pc comes back bit for bit
    p = np.array([[3e-9], [0.02]])
    assert np.array_equal(S.combined_pc(p), p[:, 0])


def test_each_threat_has_its_own_geometry_and_covariance(ev):
    act = ev.active
    assert (ev.n_threats == 3).sum() >= 20
    v = ev.v_rel
    cosang = (
        np.sum(v[:, 0] * v[:, 1], -1)
        / np.linalg.norm(v[:, 0], axis=-1)
        / np.linalg.norm(v[:, 1], axis=-1)
    )
    assert (np.abs(cosang) < 0.999).mean() > 0.9  # different crossing directions
    # per-threat covariances (their RTN frames follow each threat's velocity)
    assert not np.allclose(ev.cov_threat[act[:, 2], 1], ev.cov_threat[act[:, 2], 2])


# ------------------------------------------------------------------ controllers
def _single_min(ev, rows, k_pc, k_burn, target):
    """max over active threats of the single-threat least burn to target (a lower bound)."""
    lb = np.zeros(len(rows))
    for i in range(ev.n_slots):
        b = min_norm_burn(
            ev.r_rel[rows, i, k_pc],
            ev.v_rel[rows, i],
            ev.stm_rv[rows, k_burn],
            cov_m2=ev.cov[rows, i, k_pc],
            hbr_m=CFG.hbr_m,
            pc_target=target,
        )
        lb = np.maximum(lb, np.where(ev.active[rows, i], np.linalg.norm(b.dv_mps, axis=1), 0))
    return lb


def test_rule_clears_every_threat_at_the_cutoff(ev, rec):
    r = rec["rule_based"]
    k = cutoff_index(ev.tl.t_cdm_s, ev.tl.t_tca_s, CFG.rule_cutoff_h)
    want = ev.pc[:, k] > CFG.pc_threshold
    assert want.sum() >= 5
    np.testing.assert_array_equal(r["manoeuvres"] > 0, want)
    rows = np.flatnonzero(want)
    dv = r["dv_rows"][rows, k]
    target = CFG.pc_target * CFG.plan_margin
    after = combined_after(
        ev.r_rel[rows, :, k],
        ev.v_rel[rows],
        ev.stm_rv[rows, k],
        ev.cov[rows, :, k],
        ev.active[rows],
        CFG.hbr_m,
        dv,
    )
    assert (after <= target).all()
    shift = np.einsum("nij,nj->ni", ev.stm_rv[rows, k], dv)
    for i in range(ev.n_slots):
        pi = pc_foster(
            ev.r_rel[rows, i, k] - shift, ev.v_rel[rows, i], ev.cov[rows, i, k], CFG.hbr_m
        )
        assert (pi[ev.active[rows, i]] <= target).all()
    # never below the lower bound (the most demanding threat alone), and close to it
    lb = _single_min(ev, rows, k, k, target)
    mag = np.linalg.norm(dv, axis=1)
    assert (mag >= lb * (1 - 1e-6)).all()
    print("[measured] rule burn / single-threat lower bound:", np.round(mag / lb, 4))
    assert np.median(mag / lb) < 1.05


def test_oracle_reaches_target_and_is_not_above_the_rule(ev, rec):
    o, r = rec["optimal"], rec["rule_based"]
    need = ev.pc[:, -1] > CFG.pc_target
    np.testing.assert_array_equal(o["manoeuvres"] > 0, need)
    assert (o["pc_final"] < CFG.pc_target).all()  # the flown (nonlinear) trajectory
    # where the rule's burn also clears the final CDMs it is a candidate of the oracle's
    # problem, so the oracle spends no more
    both = (o["manoeuvres"] > 0) & (r["manoeuvres"] > 0) & (r["pc_final"] < CFG.pc_target)
    assert both.sum() >= 3
    assert (o["dv_mps"][both] <= r["dv_mps"][both] * (1 + 1e-3)).all()


def test_impulsive_acts_on_the_first_alert_of_any_threat(ev, rec):
    s = CdmSeries.from_events(ev, CFG.hbr_m)
    dv = impulsive(s, CFG)
    np.testing.assert_array_equal(dv, rec["impulsive"]["dv_rows"])
    alert = (ev.pc_threat > CFG.pc_threshold).any(axis=1)
    has = alert.any(axis=1)
    burnt = np.linalg.norm(dv, axis=-1) > 0
    assert not burnt[~has].any() and (burnt.sum(axis=1) <= 1).all()
    first = np.argmax(alert, axis=1)
    rows = np.flatnonzero(burnt.any(axis=1))
    assert (np.argmax(burnt[rows], axis=1) == first[rows]).all()
    # every alerting threat's in-plane miss is at least impulsive_miss_m after the burn
    for n in rows:
        k = first[n]
        shift = ev.stm_rv[n, k] @ dv[n, k]
        for i in np.flatnonzero(ev.pc_threat[n, :, k] > CFG.pc_threshold):
            r, v = ev.r_rel[n, i, k], ev.v_rel[n, i]
            u = v / np.linalg.norm(v)

            def perp(x, u=u):
                return np.linalg.norm(x - (x @ u) * u)

            if perp(r) < CFG.impulsive_miss_m:
                assert perp(r - shift) >= CFG.impulsive_miss_m * (1 - 1e-6)


def test_outcome_check_is_nonlinear_and_covers_every_threat(ev, rec):
    sub = _subset(ev, np.arange(8))
    o = fly(sub, np.zeros((8, ev.tl.n_cdm, 3)), CFG)
    m = o["miss_threat_m"]
    assert m.shape == (8, ev.n_slots)
    assert np.isinf(m[~sub.active]).all() and np.isfinite(m[sub.active]).all()
    np.testing.assert_array_equal(o["miss_true_m"], m.min(axis=1))
    np.testing.assert_array_equal(rec["no_action"]["miss_true_m"][:8], o["miss_true_m"])
    # the propagated truth against the straight-line miss at TCA of each threat
    rt = sub.threat_r_tca - sub.agent_r_tca[:, None]
    u = sub.v_rel / np.linalg.norm(sub.v_rel, axis=-1, keepdims=True)
    lin = np.linalg.norm(rt - np.sum(rt * u, -1, keepdims=True) * u, axis=-1)
    a = sub.active
    assert (np.abs(m[a] - lin[a]) <= 0.01 * lin[a] + 5.0).all()
    nc = rec["no_action"]
    np.testing.assert_array_equal(nc["collision"], nc["miss_true_m"] < CFG.hbr_m)
    np.testing.assert_array_equal(nc["pc_final"], ev.pc[:, -1])
    assert (nc["n_threats"] == ev.n_threats).all()


def test_metrics_are_defined_on_the_combined_pc(rec):
    m = metrics({k: {f: v for f, v in d.items() if f != "dv_rows"} for k, d in rec.items()}, CFG)
    for c, x in m.items():
        pcf = rec[c]["pc_final"]
        assert x["missed_events"]["count"] == int((pcf > CFG.pc_threshold).sum())
        assert x["collisions"]["count"] == int(rec[c]["collision"].sum())
        assert np.isfinite(x["pc_final_mean"]["mean"])
    assert m["no_action"]["missed_events"]["count"] > m["rule_based"]["missed_events"]["count"]


# ------------------------------------------------------------------ CDMs, env
def test_one_cdm_per_threat(ev, tmp_path):
    sub = _subset(ev, np.flatnonzero(ev.n_threats == 3)[:1])
    paths = write_event_cdms(CFG, sub, tmp_path)
    assert len(paths) == 3 * ev.tl.n_cdm
    e = int(sub.index[0])
    for i in range(3):
        for k in (0, ev.tl.n_cdm - 1):
            cdm = read_kvn((tmp_path / cdm_name(e, k, i)).read_text())
            assert cdm.collision_probability == sub.pc_threat[0, i, k]
            np.testing.assert_allclose(cdm.object2.r_m, sub.mean_threat[0, i, k], rtol=1e-14)


def test_env_observes_the_top_threat_and_rewards_the_combined_pc(ev, rec):
    n = 20
    src = OE.EventSource(CFG, CFG.seed)
    core = OE.OperationalCore(P23, n)
    core.load(np.arange(n), src.get(np.arange(n)))
    obs = [core.observe()]
    names = [f[0] for f in OE.FEATURES]
    top = core.top_threat()
    np.testing.assert_array_equal(top, np.argmax(ev.pc_threat[:n, :, 0], axis=1))
    lp = np.clip(np.log10(np.maximum(ev.pc[:n, 0], 1e-300)), -12, 0)
    np.testing.assert_allclose(obs[0][:, names.index("log_pc")], (lp + 6) / 6, rtol=1e-6)
    sp = np.log10(ev.speed_mps[np.arange(n), top]) / 3
    np.testing.assert_allclose(obs[0][:, names.index("log_speed")], sp, rtol=1e-6)
    for _ in range(core.K):
        res = core.step(np.zeros((n, 3)))
        obs.append(core.observe())
    assert np.isfinite(np.array(obs)).all()
    assert np.array(obs).shape[-1] == len(OE.features(core.ep))  # v2 default: 21 + 3
    pcf = core.pc_final_linear()
    np.testing.assert_array_equal(pcf, rec["no_action"]["pc_final"][:n])
    missed = -core.ep.w_missed * (pcf > CFG.pc_threshold)
    np.testing.assert_array_equal(res.components["missed_cost"], missed)


def test_multi_threat_burn_against_brute_force(ev):
    """min_norm_burn_multi against a brute-force search over 3-D burn directions (first
    point of each ray, on a fine grid, where the combined Pc meets the target), on events
    where two or more threats carry risk at the first CDM."""
    from satavoid.operational.burns import min_norm_burn_multi

    k, target = 0, 1e-5
    risky = (ev.pc_threat[:, :, k] > 0.2 * target).sum(axis=1) >= 2
    rows = np.flatnonzero(risky & (ev.pc[:, k] > 1e-4))[:3]
    assert len(rows) == 3
    dv = min_norm_burn_multi(
        ev.r_rel[rows, :, k],
        ev.v_rel[rows],
        ev.stm_rv[rows, k],
        ev.cov[rows, :, k],
        ev.active[rows],
        CFG.hbr_m,
        target,
    )
    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    for j, n in enumerate(rows):
        s = np.linalg.norm(dv[j])
        scale = np.linspace(0.0, 1.5 * s, 301)[1:]
        pts = (scale[None, :, None] * dirs[:, None]).reshape(-1, 3)
        nn = len(pts)

        def rep(x, nn=nn):
            return np.broadcast_to(x, (nn,) + x.shape)

        c = combined_after(
            rep(ev.r_rel[n, :, k]),
            rep(ev.v_rel[n]),
            rep(ev.stm_rv[n, k]),
            rep(ev.cov[n, :, k]),
            rep(ev.active[n]),
            CFG.hbr_m,
            pts,
        )
        ok = (c <= target).reshape(len(dirs), len(scale))
        first = np.where(ok.any(axis=1), scale[np.argmax(ok, axis=1)], np.inf)
        brute = first.min()
        print(
            f"[measured] event {n}: multi-threat burn {s * 1e3:.4f} mm/s, brute force "
            f"{brute * 1e3:.4f} mm/s (grid step {scale[0] * 1e3:.4f})"
        )
        assert s <= brute * (1 + 0.01) + scale[0]


def test_report_stage_with_several_threats(tmp_path):
    p = parse_params(
        {"operational": {"chunk_events": 12, "n_threats": [1, 3]}, "report": {"sample_episodes": 2}}
    )
    out = tmp_path / "operational"
    from satavoid.operational import report as R

    R.run_stage(p, out_dir=out, n_events=12, progress=False)
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["info"]["n_threats"] == [1, 3]
    samples = m["info"]["sample_events"]
    ev = S.generate(p.operational, np.array(samples))
    kvn = sorted(x.name for x in (out / "cdm").iterdir())
    want = sorted(
        cdm_name(e, k, i)
        for j, e in enumerate(samples)
        for i in range(int(ev.n_threats[j]))
        for k in range(ev.tl.n_cdm)
    )
    assert kvn == want
    assert (out / "figures" / "pc_evolution.png").is_file()
    assert json.loads((out / "headline.json").read_text())["operational"]["optimal"]
