"""The operational seed study's check and statistics (satavoid.operational.seeds), on
hand-made metrics whose answers are known."""

import numpy as np
import pytest

from satavoid.operational import criteria as C
from satavoid.operational import seeds as SD

RULE = {"pc_final_mean": 1e-5, "missed_rate": 0.0025, "unnecessary_rate": 0.0083,
        "manoeuvre_rate": 0.02, "dv_cmps_mean": 5e-4, "dv_ratio_to_rule": 1.0,
        "dv_ratio_to_oracle": 6.8, "collisions": 0}


def row(**kw):
    return {**RULE, **kw}


def test_lower_risk_at_no_more_delta_v_with_fewer_unnecessary_passes():
    c = C.beats_rule(row(pc_final_mean=5e-6, missed_rate=0.001, unnecessary_rate=0.005), RULE)
    assert c["pass"] and c["lower_risk"] and c["no_more_dv"] and c["fewer_unnecessary"]


@pytest.mark.parametrize("bad", [
    {"pc_final_mean": 2e-5},  # higher mean risk
    {"missed_rate": 0.003},  # more missed events though the mean is lower
    {"dv_cmps_mean": 5.2e-4},  # more delta-v
    {"unnecessary_rate": 0.0083},  # not fewer unnecessary manoeuvres
])
def test_each_condition_can_fail_the_check(bad):
    good = {"pc_final_mean": 5e-6, "missed_rate": 0.001, "unnecessary_rate": 0.005}
    assert not C.beats_rule(row(**{**good, **bad}), RULE)["pass"]


def test_same_risk_at_half_the_delta_v_passes():
    c = C.beats_rule(row(dv_cmps_mean=2.5e-4, unnecessary_rate=0.005), RULE)
    assert c["half_dv_same_risk"] and c["pass"] and not c["lower_risk"]
    assert not C.beats_rule(row(dv_cmps_mean=2.6e-4, unnecessary_rate=0.005), RULE)["pass"]


def test_flat_metrics_reads_the_evaluation_entry():
    m = {"pc_final_mean": {"mean": 3e-5}, "missed_events": {"rate": 0.001},
         "unnecessary_manoeuvres": {"rate": 0.01}, "manoeuvre_rate": {"rate": 0.02},
         "dv_cmps": {"mean": 1e-3}, "dv_ratio_to_oracle": {"ratio": 9.0},
         "collisions": {"count": 2}}
    rule = {**m, "dv_cmps": {"mean": 5e-4}}
    f = C.flat_metrics(m, rule)
    assert f["dv_ratio_to_rule"] == pytest.approx(2.0) and f["collisions"] == 2
    assert f["pc_final_mean"] == 3e-5 and f["dv_ratio_to_oracle"] == 9.0


def test_summary_mean_worst_seed_and_markdown():
    pytest.importorskip("rliable")
    pcs = {1: 1e-6, 2: 4e-4, 3: 2e-6}
    per = {f"dqn-seed{s}": row(pc_final_mean=p, unnecessary_rate=0.005) for s, p in pcs.items()}
    out = SD.summarize(per, RULE, ["dqn"], [1, 2, 3])
    st = out["algorithms"]["dqn"]["stats"]["pc_final_mean"]
    assert st["mean"] == pytest.approx(np.mean(list(pcs.values())))
    assert st["worst"] == 4e-4 and st["worst_seed"] == 2  # lower is better: the largest
    lo, hi = st["mean_ci95"]
    assert min(pcs.values()) <= lo <= st["mean"] <= hi <= max(pcs.values())
    checks = out["algorithms"]["dqn"]["checks"]
    assert checks["1"]["pass"] and not checks["2"]["pass"]
    assert out["algorithms"]["dqn"]["pass_all_seeds"] is False
    md = SD.markdown(out, {"events": 100, "seed": 4004, "seeds": [1, 2, 3]})
    assert "| 2 | 0.0004 |" in md and "All seeds pass: **False**" in md
    assert "Last chance" not in md
    md = SD.markdown(out, {"events": 100, "seed": 4004, "seeds": [1, 2, 3],
                           "last_chance_log10": {"dqn": -4.3}})
    assert "a wait at the final CDM above pc_threshold is a burn to 1e-4.3" in md
    assert "Trained with a cost" not in md
    md = SD.markdown(out, {"events": 100, "seed": 4004, "seeds": [1, 2, 3],
                           "last_chance_log10": {"dqn": -4.3}, "probe": "docs/probes/x.py",
                           "last_chance_cost": {"dqn": 1.0}})
    assert ("Trained with a cost of 1 reward unit on every burn the last chance forced "
            "(training env only; docs/probes/x.py).") in md


def test_a_study_of_other_params_is_not_overwritten(tmp_path):
    import json

    import pytest

    from satavoid.operational.seeds import StudyOutError, check_out

    check_out(tmp_path, "abc")  # nothing there: fine
    (tmp_path / "summary.json").write_text(json.dumps({"info": {"params_hash": "abc"}}))
    check_out(tmp_path, "abc")  # the same params: a re-run may replace it
    with pytest.raises(StudyOutError, match="params hash abc; this run def"):
        check_out(tmp_path, "def")
    (tmp_path / "summary.json").write_text("not json")
    with pytest.raises(StudyOutError, match="params hash None"):
        check_out(tmp_path, "def")
    # the same params, another training recipe (a probe's, docs/probes/): not replaced
    probe = {"probe": "docs/probes/x.py", "last_chance_cost": {"dqn": 1.0}}
    (tmp_path / "summary.json").write_text(json.dumps({"info": {"params_hash": "abc",
                                                                **probe}}))
    check_out(tmp_path, "abc", probe)  # the same probe and cost: a re-run
    with pytest.raises(StudyOutError, match="same params trained otherwise.*probe"):
        check_out(tmp_path, "abc")  # the pipeline's recipe over a probe's study
    with pytest.raises(StudyOutError, match=r"last_chance_cost: \{'dqn': 1.0\} there, "
                                            r"\{'dqn': 2.0\} in this run"):
        check_out(tmp_path, "abc", {**probe, "last_chance_cost": {"dqn": 2.0}})
    (tmp_path / "summary.json").write_text(json.dumps({"info": {"params_hash": "abc"}}))
    with pytest.raises(StudyOutError, match="same params trained otherwise"):
        check_out(tmp_path, "abc", probe)  # a probe over the pipeline's study


def _per(algos, seeds, k=0):
    rng = np.random.default_rng(11 + k)
    return {f"{a}-seed{s}": row(pc_final_mean=float(rng.uniform(1e-6, 2e-5)),
                                 missed_rate=float(rng.uniform(0, 0.004)),
                                 unnecessary_rate=float(rng.uniform(0, 0.01)),
                                 dv_cmps_mean=float(rng.uniform(3e-4, 7e-4)))
            for a in algos for s in seeds}


def test_an_algorithms_intervals_do_not_depend_on_the_others():
    pytest.importorskip("rliable")
    seeds = [1, 2, 3, 4, 5]
    per = {**_per(["ppo"], seeds, 1), **_per(["dqn"], seeds, 2)}
    both = SD.summarize(per, RULE, ["ppo", "dqn"], seeds)["algorithms"]["dqn"]
    alone = SD.summarize({k: v for k, v in per.items() if k.startswith("dqn")}, RULE, ["dqn"],
                         seeds)["algorithms"]["dqn"]
    assert both == alone
    lo, hi = both["stats"]["pc_final_mean"]["mean_ci95"]
    assert lo < both["stats"]["pc_final_mean"]["mean"] < hi


def test_summary_only_recomputes_a_study_from_its_per_seed_rows(tmp_path, capsys):
    pytest.importorskip("rliable")
    import json

    from satavoid.cli import main
    from satavoid.operational.seeds import StudyOutError

    seeds = [1, 2, 3]
    summary = SD.summarize(_per(["dqn"], seeds), RULE, ["dqn"], seeds)
    info = {"events": 100, "seed": 4004, "seeds": seeds, "algorithms": ["dqn"],
            "params_hash": "abc"}
    SD.write(tmp_path, info, summary)
    good = {f: (tmp_path / f).read_bytes() for f in ("summary.json", "table.md")}
    # a study written with other (stale) statistics is rewritten from its rows alone
    stale = json.loads(good["summary.json"])
    stale["algorithms"]["dqn"]["stats"]["pc_final_mean"]["mean_ci95"] = [0.0, 1.0]
    stale["algorithms"]["dqn"]["checks"] = {}
    (tmp_path / "summary.json").write_text(json.dumps(stale))
    (tmp_path / "table.md").write_text("old\n")
    assert main(["operational-seeds", "--summary-only", "--out", str(tmp_path)]) == 0
    assert {f: (tmp_path / f).read_bytes() for f in good} == good
    with pytest.raises(StudyOutError, match="no summary.json"):
        SD.resummarize(tmp_path / "none")
    assert main(["operational-seeds", "--summary-only", "--out", str(tmp_path / "none")]) == 2
    capsys.readouterr()
