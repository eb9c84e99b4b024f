"""The operational profile's report stage (satavoid.operational.report): every output,
byte-identical reruns, the figures' artists, the sample CDMs read back by our reader and by
the independent ccsds_ndm, the atomic swap, the CLI / pipeline entry point."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pandas as pd
import pytest

from satavoid.config import Params
from satavoid.operational import report as R
from satavoid.operational import scenario as S
from satavoid.operational.cdm_out import cdm_name, utc
from satavoid.operational.evaluate import evaluate, metrics
from satavoid.risk.cdm import pc_inputs, read_kvn
from satavoid.risk.pc import pc_foster

ROOT = Path(__file__).resolve().parents[1]
PARAMS = Params()
CFG = PARAMS.operational.model_copy(update={"chunk_events": 25})  # 2 chunks
PARAMS = PARAMS.model_copy(update={"operational": CFG})
N = 40
FIGS = ("dv_vs_risk", "decision_times", "pc_evolution")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    outs = []
    for i in range(2):
        out = tmp_path_factory.mktemp(f"run{i}") / "operational"
        R.run_stage(PARAMS, out_dir=out, n_events=N, progress=False)
        outs.append(out)
    return outs


@pytest.fixture(scope="module")
def records():
    return evaluate(CFG, N, keep_dv=True)


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}


def test_stage_writes_every_file(runs):
    out = runs[0]
    info = json.loads((out / "metrics.json").read_text())["info"]
    samples = info["sample_events"]
    assert len(samples) == PARAMS.report.sample_episodes
    k = S.timeline(CFG).n_cdm
    want = {"metrics.json", "headline.json", "table.md", "table.csv", "table.tex"}
    want |= {f"figures/{f}.{e}" for f in FIGS for e in ("png", "svg")}
    want |= {f"cdm/{cdm_name(e, j)}" for e in samples for j in range(k)}
    assert _files(out) == want
    # nothing left beside it (the temporary folder was swapped in)
    assert [p.name for p in out.parent.iterdir()] == ["operational"]
    for f in FIGS:
        img = mpimg.imread(out / "figures" / f"{f}.png")
        assert img.shape[0] > 400 and img.shape[1] > 800


def test_two_runs_are_byte_identical(runs):
    a, b = runs
    for rel in sorted(_files(a)):
        if rel.endswith((".json", ".csv", ".md", ".tex", ".kvn", ".svg")):
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_metrics_headline_and_table_agree_with_the_records(runs, records):
    out = runs[0]
    m = json.loads((out / "metrics.json").read_text())["controllers"]
    assert m == json.loads(json.dumps(metrics(records, CFG, CFG.seed)))
    head = json.loads((out / "headline.json").read_text())
    assert list(head) == ["operational"]
    h = head["operational"]
    assert set(h) == {"no_action", "rule_based", "rule_final_cdm", "impulsive", "optimal"}
    for c, r in records.items():
        assert h[c]["collisions"] == int(r["collision"].sum())
        assert h[c]["missed_event_rate"] == pytest.approx(
            np.mean(r["pc_final"] > CFG.pc_threshold), rel=1e-5)
        assert h[c]["dv_cmps_mean"] == pytest.approx(np.mean(r["dv_mps"]) * 100, rel=1e-5)
    assert h["optimal"]["dv_ratio_to_oracle"] == 1.0
    csv = pd.read_csv(out / "table.csv", float_precision="round_trip").set_index("controller")
    for c in records:
        x = m[c]["unnecessary_manoeuvres"]
        assert csv.loc[c, "unnecessary_manoeuvre_rate"] == x["rate"]
        assert [csv.loc[c, "unnecessary_manoeuvre_rate_ci95_lo"],
                csv.loc[c, "unnecessary_manoeuvre_rate_ci95_hi"]] == x["ci95"]
        assert csv.loc[c, "pc_final_max"] == m[c]["pc_final_max"]
    md = (out / "table.md").read_text()
    assert "Missed (pc_final > 1e-4)" in md and "Oracle (final CDM)" in md
    rb = m["rule_based"]["manoeuvre_rate"]
    assert (f"{100 * rb['rate']:.2f} [{100 * rb['ci95'][0]:.2f}, "
            f"{100 * rb['ci95'][1]:.2f}]%") in md
    assert "\\toprule" in (out / "table.tex").read_text()


def test_keep_dv_burns_add_up_to_the_delta_v(records):
    for r in records.values():
        dv = r["dv_cdm_mps"]
        assert dv.shape == (N, S.timeline(CFG).n_cdm, 3)
        np.testing.assert_allclose(np.linalg.norm(dv, axis=-1).sum(1), r["dv_mps"], rtol=1e-12)
        assert np.array_equal((np.linalg.norm(dv, axis=-1) > 0).sum(1), r["manoeuvres"])


def test_sample_events_follow_the_rule(records):
    s = R.sample_events(records, CFG, 3)
    rb = records["rule_based"]
    first_rule = int(np.flatnonzero(rb["manoeuvres"] > 0)[0])
    assert s[0] == first_rule and len(set(s)) == 3
    assert R.sample_events(records, CFG, 1) == [first_rule]


def _gids(ax):
    return [a.get_gid() for a in ax.get_children() if a.get_gid()]


def test_dv_vs_risk_has_the_threshold_lines_and_every_event(records):
    fig = R.fig_dv_vs_risk(records, CFG)
    axes = [a for a in fig.axes if a.get_visible()]
    assert len(axes) == len(records)
    for ax, c in zip(axes, R.order_controllers(records)):
        lines = {ln.get_gid(): ln.get_ydata()[0] for ln in ax.get_lines()}
        assert lines == {"pc_threshold": CFG.pc_threshold, "pc_target": CFG.pc_target}
        assert ax.get_yscale() == "log"
        pts = sum(len(col.get_offsets()) for col in ax.collections)
        assert pts == N
        assert ax.get_title().startswith(f"{R.name(c)}: ")
    R._plt()[1].close(fig)


def test_decision_times_bars_count_the_manoeuvres_per_cdm(records):
    tl = S.timeline(CFG)
    fig = R.fig_decision_times(records, CFG, tl)
    ax = fig.axes[0]
    for c, r in records.items():
        bars = [p for p in ax.patches if p.get_gid() == f"bars_{c}"]
        want = (np.linalg.norm(r["dv_cdm_mps"], axis=-1) > 0).sum(0)
        assert [b.get_height() for b in bars] == list(want)
    assert "rule_cutoff" in _gids(ax)
    # the rule decides at the cut-off CDM: its bars lie outside the 'after cut-off' band
    rule = [p for p in ax.patches if p.get_gid() == "bars_rule_based" and p.get_height() > 0]
    assert rule and all(p.get_x() > R.cutoff_edge_h(CFG) for p in rule)
    assert all(abs(p.get_x() + p.get_width() / 2 - CFG.rule_cutoff_h) < CFG.cdm_interval_h / 2
               for p in rule)
    R._plt()[1].close(fig)


def test_pc_evolution_marks_each_burn_at_its_cdm(records):
    tl = S.timeline(CFG)
    s = R.sample_events(records, CFG, 3)
    ev = S.generate(CFG, np.array(s))
    fig = R.fig_pc_evolution(ev, records, CFG)
    lead_h = (tl.t_tca_s - tl.t_cdm_s) / 3600.0
    assert len(fig.axes) == 3
    for j, ax in enumerate(fig.axes):
        i = s[j]
        curve = [ln for ln in ax.get_lines() if ln.get_gid() == "pc_curve"][0]
        np.testing.assert_array_equal(curve.get_ydata(), np.maximum(ev.pc[j], R.PC_FLOOR))
        assert np.array_equal(ev.pc[j, 0], records["no_action"]["pc_first"][i])
        assert {"pc_threshold", "pc_target"} <= set(_gids(ax))
        for c, r in records.items():
            k = np.flatnonzero(np.linalg.norm(r["dv_cdm_mps"][i], axis=-1) > 0)
            marks = [a for a in ax.collections if a.get_gid() == f"burn_{c}"]
            got = marks[0].get_offsets()[:, 0] if marks else np.array([])
            np.testing.assert_array_equal(got, lead_h[k])
    R._plt()[1].close(fig)


def test_cdm_files_read_back_with_the_event_pc(runs):
    out = runs[0]
    samples = json.loads((out / "metrics.json").read_text())["info"]["sample_events"]
    ev = S.generate(CFG, np.array(samples))
    tl = ev.tl
    for j, e in enumerate(samples):
        for k in range(tl.n_cdm):
            cdm = read_kvn((out / "cdm" / cdm_name(e, k)).read_text())
            assert cdm.collision_probability == ev.pc[j, k]
            assert cdm.creation_date == utc(CFG.epoch_utc, tl.t_cdm_s[k])
            r, v, c = pc_inputs(cdm)
            pc = pc_foster(r, v, c[:3, :3], CFG.hbr_m)
            assert pc == pytest.approx(ev.pc[j, k], rel=1e-9, abs=1e-300)
            np.testing.assert_allclose(cdm.object1.r_m, ev.mean_agent[j, k], rtol=1e-14)


def test_cdm_files_parse_with_the_independent_reader(runs):
    ndm = pytest.importorskip("ccsds_ndm", reason="independent CDM reader ccsds-ndm-py")
    out = runs[0]
    samples = json.loads((out / "metrics.json").read_text())["info"]["sample_events"]
    ev = S.generate(CFG, np.array(samples[:1]))
    for k in (0, ev.tl.n_cdm - 1):
        msg = ndm.Cdm.from_file(str(out / "cdm" / cdm_name(samples[0], k)))
        rel = msg.body.relative_metadata_data
        assert rel.collision_probability == ev.pc[0, k]
        assert msg.header.creation_date.startswith("2025-03-0")
        sv = msg.body.segments[1].data.state_vector
        np.testing.assert_allclose(np.array([sv.x, sv.y, sv.z]) * 1e3, ev.mean_threat[0, 0, k],
                                   rtol=1e-14)


def test_failed_write_keeps_the_old_report(tmp_path, monkeypatch, runs):
    out = tmp_path / "operational"
    out.mkdir()
    (out / "metrics.json").write_text("old")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(R, "headline", boom)  # after metrics.json went into the temp folder
    with pytest.raises(RuntimeError, match="disk full"):
        R.run_stage(PARAMS, out_dir=out, n_events=5, progress=False)
    assert (out / "metrics.json").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["operational"]


def test_bad_event_count_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="events"):
        R.run_stage(PARAMS, out_dir=tmp_path / "x", n_events=0, progress=False)


def test_cli_and_pipeline_entry_point(tmp_path):
    from satavoid.cli import main

    shim = (ROOT / "pipeline" / "evaluate_operational.py").read_text()
    assert '"operational-eval"' in shim
    out = tmp_path / "ops"
    assert main(["operational-eval", "--params", str(ROOT / "params.yaml"), "--events", "4",
                 "--controllers", "no_action,rule_based", "--out", str(out)]) == 0
    h = json.loads((out / "headline.json").read_text())
    assert set(h["operational"]) == {"no_action", "rule_based"}
    assert json.loads((out / "metrics.json").read_text())["info"]["events"] == 4
    with pytest.raises(SystemExit, match="valid"):
        main(["operational-eval", "--params", str(ROOT / "params.yaml"), "--controllers",
              "bogus", "--out", str(out)])
