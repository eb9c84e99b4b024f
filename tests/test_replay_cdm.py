"""satavoid.evaluation.replay_cdm and `satavoid replay-cdm`: an operator's CDM replayed
against the controllers (the shipped examples of docs/examples/, a real NASA CARA CDM,
malformed messages, the command line)."""

from __future__ import annotations

import io
import json
import math
import re
import zipfile
from datetime import datetime, timedelta
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.cli import main
from satavoid.config import REPO_ROOT, Params
from satavoid.controllers import make_controller
from satavoid.controllers.model_spec import model_spec, with_spec
from satavoid.evaluation.replay_cdm import (
    COLUMNS,
    ReplayError,
    cdm_to_blueprint,
    fly,
    read_cdm_text,
    replay,
)
from satavoid.evaluation.runner import run_controller
from satavoid.risk.cdm import CdmError, pc_inputs, read_kvn, write_kvn
from satavoid.risk.pc import pc_foster
from tests.conftest import make_params

EXAMPLES = Path(REPO_ROOT) / "docs" / "examples"
SHIPPED = sorted(p for p in EXAMPLES.iterdir() if p.suffix in (".kvn", ".xml"))
CROSSING = EXAMPLES / "geo-crossing.kvn"
CARA = Path(__file__).parent / "data" / "risk"
TERRA = CARA / "cdm" / "000025994_conj_000037558_20210324_151047_20210323_154356.cdm"
FAST = ["no_action", "optimal"]
PARAMS = Params()  # the defaults, equal to params.yaml (tested in test_config)
R_EFF_M = PARAMS.scenario.r_eff_m


@cache
def _replayed(path: Path) -> pd.DataFrame:
    return replay(path, PARAMS, FAST, models_dir="/nonexistent")


def _line(text: str, key: str, occurrence: int = 0) -> int:
    """The test's own search: 1-based line of the occurrence-th `KEY =` (KVN) or <KEY (XML)."""
    hits = [n for n, ln in enumerate(text.splitlines(), 1)
            if re.match(rf"\s*{key}\s*=", ln) or re.search(rf"<{key}[ >]", ln)]
    return hits[occurrence]


def _edit(text: str, key: str, value: str, occurrence: int = 0) -> str:
    """`text` with the value of the occurrence-th KVN `KEY = value [unit]` replaced."""
    lines = text.splitlines()
    n = _line(text, key, occurrence) - 1
    unit = re.search(r"\[[^\]]*\]\s*$", lines[n])
    lines[n] = f"{key} = {value}" + (f" {unit.group(0)}" if unit else "")
    return "\n".join(lines) + "\n"


def _write(tmp_path: Path, text: str, name: str = "bad.kvn") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- examples
def test_the_examples_are_shipped_in_both_formats():
    assert {p.suffix for p in SHIPPED} == {".kvn", ".xml"} and len(SHIPPED) >= 3, SHIPPED
    assert (EXAMPLES / "README.md").is_file()


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_each_example_replays_no_action_keeps_the_pc_and_optimal_lowers_it(path):
    df = _replayed(path)
    assert list(df.columns) == list(COLUMNS)
    assert list(df.controller) == FAST
    na, opt = df.iloc[0], df.iloc[1]
    cdm, _ = read_cdm_text(path)
    r, v, cov = pc_inputs(cdm)
    pc0 = pc_foster(r, v, cov[:3, :3], R_EFF_M)
    assert (df.pc_before == pc0).all()
    # the examples state the Pc the project computes for them (HBR = r_eff)
    assert cdm.collision_probability == pytest.approx(pc0, rel=1e-9)
    # no action flies the planned trajectory: same Pc, no delta-v, the CDM's miss
    assert na.pc_after == pytest.approx(na.pc_before, rel=1e-6)
    assert na.delta_v_mps == 0.0
    assert na.miss_m == pytest.approx(np.linalg.norm(r), abs=1e-3)
    assert na.outcome == "collision" and na.miss_m < R_EFF_M  # the examples collide
    assert na.t_ca_s == pytest.approx(df.attrs["lead_s"], abs=1e-3)
    # the optimal manoeuvre clears r_eff, and so lowers the Pc
    assert opt.outcome == "success" and opt.delta_v_mps > 0
    assert opt.miss_m >= R_EFF_M and opt.min_distance_m >= R_EFF_M
    assert opt.pc_after < opt.pc_before


def test_kvn_and_xml_of_the_same_conjunction_give_the_same_rows():
    kvn, xml = EXAMPLES / "eval-00010-T0.kvn", EXAMPLES / "eval-00010-T0.xml"
    assert kvn in SHIPPED and xml in SHIPPED
    pd.testing.assert_frame_equal(_replayed(kvn), _replayed(xml), check_exact=True)


def test_a_real_cara_cdm_replays_with_cara_s_pc():
    """A NASA CARA CDM (LEO, EME2000): with CARA's HBR the no-action Pc is CARA's."""
    case = next(c for c in json.loads((CARA / "cara_pc_method_conjunctions.json").read_text())
                ["cases"] if TERRA.name.startswith(c["id"]))
    df = replay(TERRA, PARAMS, ["no_action"], hbr_m=case["hbr_m"])
    row = df.iloc[0]
    assert row.pc_before == pytest.approx(case["pc2d_noadj"], rel=1e-3)
    assert row.pc_after == pytest.approx(row.pc_before, rel=1e-6)
    assert row.miss_m == pytest.approx(case["miss_m"], abs=0.05)


# ----------------------------------------------------------------------------- blueprint
def test_the_blueprint_coasts_onto_the_cdm_states_at_tca():
    cdm, text = read_cdm_text(CROSSING)
    ctrl_s = PARAMS.physics.control_interval_s
    lo, hi = PARAMS.scenario.collision.ttc_steps
    for lead, want_steps in ((None, (lo + hi) // 2), (5, 5)):
        bp = cdm_to_blueprint(cdm, PARAMS, lead, text=text)
        lead_s = want_steps * ctrl_s
        assert list(bp.threat_tca_s) == [lead_s] and list(bp.threat_index) == [0]
        assert bp.n_debris == 1
        tca = datetime.fromisoformat(cdm.tca)
        assert datetime.fromisoformat(bp.epoch_utc) == tca - timedelta(seconds=lead_s)
        np.testing.assert_array_equal(bp.threat_miss_m[0], cdm.object2.r_m - cdm.object1.r_m)
        assert bp.threat_rel_speed_mps[0] == pytest.approx(
            np.linalg.norm(cdm.object2.v_mps - cdm.object1.v_mps), rel=1e-15)
        sc = PARAMS.scenario
        assert (bp.agent_mass_kg, bp.agent_fuel_kg, bp.r_eff_m) == (
            sc.agent_mass_kg, sc.agent_fuel_kg, sc.r_eff_m)
        ph = PARAMS.physics
        table = ephemeris_table(bp.epoch_utc, PARAMS.env.max_steps * ctrl_s + ctrl_s,
                                ph.ephemeris_grid_s, PARAMS.ephemeris())
        r, v = D.propagate(np.stack([bp.agent_r_m, bp.debris_r_m[0]]),
                           np.stack([bp.agent_v_mps, bp.debris_v_mps[0]]),
                           ph.integration_step_s, int(lead_s / ph.integration_step_s), table,
                           ph.ephemeris_grid_s, D.force_model_from(ph), ph.integrator)
        np.testing.assert_allclose(r, np.stack([cdm.object1.r_m, cdm.object2.r_m]), rtol=0,
                                   atol=1e-6)
        np.testing.assert_allclose(v, np.stack([cdm.object1.v_mps, cdm.object2.v_mps]),
                                   rtol=0, atol=1e-9)
        # the backward propagation really moved the states (not a copy of the TCA states)
        assert np.linalg.norm(bp.agent_r_m - cdm.object1.r_m) > 1e5


@pytest.mark.parametrize("name", FAST)
def test_the_flight_reports_what_the_evaluation_runner_reports(name):
    cdm, text = read_cdm_text(CROSSING)
    bp = cdm_to_blueprint(cdm, PARAMS, text=text)
    f = fly(PARAMS, make_controller(name, PARAMS), bp)
    row = run_controller(PARAMS, make_controller(name, PARAMS), [bp], risk=False).iloc[0]
    assert (f.outcome, f.delta_v_mps, f.min_distance_m) == (
        row.outcome, row.delta_v_mps, row.min_distance_m)
    assert f.miss_m == pytest.approx(row.min_distance_m, rel=1e-9)  # one object: the threat
    assert np.linalg.norm(f.r_rel_m) == pytest.approx(f.miss_m, rel=1e-9)


def test_pc_after_uses_the_cdm_covariances_not_the_class_defaults(tmp_path):
    cdm = read_kvn(CROSSING.read_text())
    for o in (cdm.object1, cdm.object2):
        o.cov_rtn = o.cov_rtn * 0.25
    df = replay(_write(tmp_path, write_kvn(cdm), "tight.kvn"), PARAMS, FAST)
    r, v, cov = pc_inputs(cdm)
    pc0 = pc_foster(r, v, cov[:3, :3], R_EFF_M)
    assert df.pc_before.iloc[0] == pc0
    assert not math.isclose(pc0, _replayed(CROSSING).pc_before.iloc[0], rel_tol=0.1)
    assert df.pc_after.iloc[0] == pytest.approx(pc0, rel=1e-6)
    opt, opt_wide = df.iloc[1], _replayed(CROSSING).iloc[1]
    assert opt.delta_v_mps == opt_wide.delta_v_mps  # the same flight (controllers see no Pc)
    assert opt.pc_after < pc0 and not math.isclose(opt.pc_after, opt_wide.pc_after,
                                                   rel_tol=0.1)


def test_hbr_option_sets_the_hard_body_radius():
    df = replay(CROSSING, PARAMS, ["no_action"], hbr_m=20.0)
    cdm, _ = read_cdm_text(CROSSING)
    r, v, cov = pc_inputs(cdm)
    assert df.pc_before.iloc[0] == pc_foster(r, v, cov[:3, :3], 20.0)
    assert df.attrs["hbr_m"] == 20.0
    for bad in (0.0, -5.0, math.inf, math.nan):
        with pytest.raises(ReplayError, match="--hbr"):
            replay(CROSSING, PARAMS, ["no_action"], hbr_m=bad)


def test_estimated_knowledge_is_replaced_by_the_cdm_states():
    p = make_params({"env": {"knowledge": "estimated"}})
    seen = []
    df = replay(CROSSING, p, ["no_action"], echo=seen.append)
    assert any("env.knowledge" in s for s in seen)
    assert df.pc_after.iloc[0] == pytest.approx(df.pc_before.iloc[0], rel=1e-6)


# ----------------------------------------------------------------------------- controllers
def test_default_controllers_skip_missing_models_with_a_notice(tmp_path):
    seen = []
    df = replay(CROSSING, PARAMS, None, models_dir=tmp_path, echo=seen.append)
    assert list(df.controller) == ["no_action", "rule_based", "impulsive", "optimal"]
    for algo in ("ppo", "dqn"):
        assert any(s.startswith(f"NOTICE: skipped {algo}: no model at {tmp_path / algo}")
                   for s in seen), seen
    assert (df.pc_before == df.pc_before.iloc[0]).all()


def test_a_model_trained_with_other_settings_is_skipped_naming_the_key(tmp_path):
    other = make_params({"env": {"position_scale_m": 12345.0}})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("data", "{}")
    (tmp_path / "ppo").mkdir()
    (tmp_path / "ppo" / "model.zip").write_bytes(with_spec(buf.getvalue(),
                                                           model_spec(other, "ppo")))
    seen = []
    df = replay(CROSSING, PARAMS, ["no_action", "ppo"], models_dir=tmp_path, echo=seen.append)
    assert list(df.controller) == ["no_action"]
    assert any("skipped ppo" in s and "env.position_scale_m" in s for s in seen), seen


@pytest.mark.parametrize("names, match", [(["no_action", "nope"], "unknown controller 'nope'"),
                                          (["optimal", "optimal"], "listed twice"),
                                          ([], "no controller")])
def test_bad_controller_lists_are_errors(names, match):
    with pytest.raises(ReplayError, match=match):
        replay(CROSSING, PARAMS, names)


def test_only_unavailable_controllers_is_an_error(tmp_path):
    with pytest.raises(ReplayError, match="none of the controllers.*no model at"):
        replay(CROSSING, PARAMS, ["ppo"], models_dir=tmp_path)


# ----------------------------------------------------------------------------- malformed
def _expect(path: Path, match: str, **kw) -> str:
    with pytest.raises(CdmError) as ex:
        replay(path, PARAMS, ["no_action"], **kw)
    msg = str(ex.value)
    assert str(path) in msg and re.search(match, msg), msg
    assert "\n" not in msg
    return msg


def test_non_inertial_ref_frame_names_the_keyword_and_line(tmp_path):
    text = _edit(CROSSING.read_text(), "REF_FRAME", "ITRF", 1)
    _expect(_write(tmp_path, text),
            rf"line {_line(text, 'REF_FRAME', 1)}: OBJECT2 REF_FRAME = 'ITRF' is not an "
            "inertial frame")


def test_non_inertial_ref_frame_in_xml_names_the_xml_line(tmp_path):
    text = (EXAMPLES / "eval-00010-T0.xml").read_text()
    n = _line(text, "REF_FRAME", 0)
    lines = text.splitlines()
    lines[n - 1] = lines[n - 1].replace(">GCRF<", ">ITRF<")
    _expect(_write(tmp_path, "\n".join(lines) + "\n", "bad.xml"),
            rf"line {n}: OBJECT1 REF_FRAME = 'ITRF'")


@pytest.mark.parametrize("lead", [0, -3, PARAMS.env.max_steps, 2.5])
def test_tca_outside_the_episode_names_tca_and_lead_steps(lead):
    n = _line(CROSSING.read_text(), "TCA")
    _expect(CROSSING, rf"line {n}: TCA .*lead_steps {lead!r} puts the TCA outside the "
            rf"propagation span.*1\.\.{PARAMS.env.max_steps - 1}", lead_steps=lead)


def test_tca_outside_the_ephemeris_range_names_tca(tmp_path):
    text = _edit(CROSSING.read_text(), "TCA", "2100-01-01T00:05:00.000")
    _expect(_write(tmp_path, text), rf"line {_line(text, 'TCA')}: TCA 2100-01-01T00:05:00.000: "
            r"the episode around it .* outside 1950\.\.2100")


def test_a_state_inside_the_earth_is_not_an_earth_orbit(tmp_path):
    text = CROSSING.read_text()
    for k, x in (("X", "3000.0"), ("Y", "-2000.0"), ("Z", "100.0")):
        text = _edit(text, k, x, 1)
    _expect(_write(tmp_path, text),
            rf"line {_line(text, 'X', 1)}: OBJECT2 X, Y, Z: radius 3606\.938 km is inside the "
            "Earth")


def test_an_unbound_state_is_not_an_earth_orbit(tmp_path):
    text = _edit(CROSSING.read_text(), "Z_DOT", "5.0", 1)
    _expect(_write(tmp_path, text), rf"line {_line(text, 'X_DOT', 1)}: OBJECT2 X_DOT, Y_DOT, "
            "Z_DOT: speed .* escape speed .* not a bound Earth orbit")


def test_a_suborbital_state_is_not_an_earth_orbit(tmp_path):
    text = CROSSING.read_text()
    for k in ("X_DOT", "Y_DOT", "Z_DOT"):
        text = _edit(text, k, "0.1", 0)
    _expect(_write(tmp_path, text), rf"line {_line(text, 'X_DOT', 0)}: OBJECT1 X_DOT, Y_DOT, "
            "Z_DOT: .*perigee radius .* below the Earth's surface")


def test_zero_relative_speed_names_the_velocity(tmp_path):
    text = CROSSING.read_text()
    cdm = read_kvn(text)
    for k, x in zip(("X_DOT", "Y_DOT", "Z_DOT"), cdm.object1.v_mps / 1e3):
        text = _edit(text, k, repr(float(x)), 1)
    _expect(_write(tmp_path, text), rf"line {_line(text, 'X_DOT', 1)}: OBJECT2 X_DOT.*"
            "relative speed")


def test_a_singular_covariance_names_the_covariance_keywords(tmp_path):
    cdm = read_kvn(CROSSING.read_text())
    for o in (cdm.object1, cdm.object2):
        o.cov_rtn = np.zeros((6, 6))
    text = write_kvn(cdm)
    _expect(_write(tmp_path, text), rf"line {_line(text, 'CR_R')}: OBJECT1 \+ OBJECT2 "
            r"covariance \(CR_R \.\. CN_N\)")


def test_reader_errors_come_through_with_file_keyword_and_line(tmp_path):
    text = CROSSING.read_text()
    n = _line(text, "MISS_DISTANCE")
    lines = text.splitlines()
    del lines[n - 1]
    _expect(_write(tmp_path, "\n".join(lines) + "\n"), "missing mandatory keyword "
            "MISS_DISTANCE .*line")
    _expect(_write(tmp_path, _edit(text, "CT_T", "-1.0", 1), "npsd.kvn"),
            "OBJECT2 .*not positive semi-definite")


# ----------------------------------------------------------------------------- CLI
def test_cli_prints_the_table_and_writes_the_csv(tmp_path, capsys):
    out = tmp_path / "rows.csv"
    rc = main(["replay-cdm", str(CROSSING), "--controllers", "no_action,optimal",
               "--lead-steps", "18", "--hbr", "60", "--models-dir", str(tmp_path),
               "--csv", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "Pc before (Foster, HBR 60 m" in text and "TCA placed 18 control steps" in text
    assert re.search(r"^\s*controller\s+outcome\s+pc_before\s+pc_after", text, re.M), text
    assert re.search(r"^\s*no_action\s+collision\s", text, re.M), text
    rows = pd.read_csv(out)
    assert list(rows.columns) == list(COLUMNS) and list(rows.controller) == FAST


@pytest.mark.parametrize("args, match", [
    (["--lead-steps", "0"], r"lead_steps 0"),
    (["--controllers", "no_action,warp"], r"unknown controller 'warp'"),
    (["--hbr", "-1"], r"--hbr"),
])
def test_cli_errors_are_one_clean_line_and_exit_2(args, match, capsys):
    assert main(["replay-cdm", str(CROSSING), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("satavoid replay-cdm: error: ") and err.count("\n") == 1, err
    assert re.search(match, err) and "Traceback" not in err


def test_cli_malformed_cdm_is_one_clean_line_naming_keyword_and_line(tmp_path, capsys):
    text = _edit(CROSSING.read_text(), "REF_FRAME", "ITRF", 0)
    bad = _write(tmp_path, text)
    assert main(["replay-cdm", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("satavoid replay-cdm: error: "), err
    assert f"line {_line(text, 'REF_FRAME', 0)}: OBJECT1 REF_FRAME" in err
    assert main(["replay-cdm", str(tmp_path / "missing.kvn")]) == 2
    assert "cannot read" in capsys.readouterr().err
