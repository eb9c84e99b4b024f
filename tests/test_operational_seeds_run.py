"""`satavoid operational-seeds` end to end on a tiny study (satavoid.operational.seeds.run):
two PPO seeds trained with the v2 recipe from a params file, evaluated with the rule on the
same events; the summary agrees with the per-model metrics it was made from, the seeds are
different trainings, and a second run reuses the trainings and writes the same summary."""

from __future__ import annotations

import json
import zipfile

import yaml

from satavoid.operational import seeds as SD
from satavoid.operational.env import HISTORY_FEATURES
from tests.conftest import make_params

N = 40
SMALL_PPO = {"total_timesteps": 1344, "n_envs": 4, "rollout_episodes": 2, "batch_size": 84,
             "n_epochs": 2}
V2 = {"history_features": True, "w_unnecessary": 1.0, "late_start_fraction": 0.2,
      "late_start_cdms": 3}


def test_seed_study_end_to_end_and_resume(tmp_path, capsys):
    params = make_params({"operational": {"events": N, "chunk_events": N, "env": V2,
                                          "learned": {"ppo": SMALL_PPO}}})
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params.model_dump(mode="json"), sort_keys=False))
    work, out = tmp_path / "work", tmp_path / "out"
    seeds = [1, 2]
    first = SD.run(params, str(path), seeds, ["ppo"], work=work, out=out, progress=False)
    log1 = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    metrics = json.loads((work / "metrics.json").read_text())
    assert summary["info"]["params_hash"] == params.hash() and summary["info"]["events"] == N
    # the recipe it trained with is in the summary and the table, not only behind the hash
    assert {k: summary["info"]["training_env"][k] for k in V2} == V2
    assert summary["info"]["training_env"] == params.operational.env.model_dump(mode="json")
    assert "history_features True, w_unnecessary 1.0, late_start_fraction 0.2" in (
        out / "table.md").read_text()
    rule = SD.flat_metrics(metrics["rule_based"], metrics["rule_based"])
    assert summary["rule_based"] == rule
    ppo = summary["algorithms"]["ppo"]
    rows = {}
    for s in seeds:
        m = metrics[f"ppo-seed{s}"]
        rows[s] = SD.flat_metrics(m, metrics["rule_based"])
        assert ppo["seeds"][str(s)] == rows[s]
        assert ppo["checks"][str(s)] == SD.beats_rule(rows[s], rule)
        with zipfile.ZipFile(work / "models" / f"ppo-seed{s}" / "model.zip") as zf:
            spec = json.loads(zf.read("satavoid.json"))
        assert spec["params_hash"] == params.hash()
        assert spec["features"][-len(HISTORY_FEATURES):] == [f[0] for f in HISTORY_FEATURES]
    mean = sum(rows[s]["dv_cmps_mean"] for s in seeds) / len(seeds)
    assert abs(ppo["stats"]["dv_cmps_mean"]["mean"] - mean) <= 1e-12 * max(mean, 1e-300)
    assert ppo["pass_all_seeds"] == all(c["pass"] for c in ppo["checks"].values())
    # two trainings, not one copied: the seeds' saved weights differ
    z1, z2 = ((work / "models" / f"ppo-seed{s}" / "model.zip").read_bytes() for s in seeds)
    assert z1 != z2
    assert "All seeds pass" in (out / "table.md").read_text()
    assert '"skipped": true' not in log1
    # a second run finds both trainings done (same params hash and seed) and reproduces
    second = SD.run(params, str(path), seeds, ["ppo"], work=work, out=out, progress=False)
    log2 = capsys.readouterr().out
    assert log2.count('"skipped": true') == len(seeds)
    assert second == first
    assert json.loads((out / "summary.json").read_text()) == summary
