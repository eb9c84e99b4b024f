"""The evaluate stage: determinism, traceability of every metric, clean failures."""

import json

import numpy as np
import pandas as pd
import pyarrow.dataset as ds
import pytest

from satavoid.config import ConfigError
from satavoid.env.reward import COMPONENTS
from satavoid.evaluation import evaluate
from satavoid.evaluation.metrics import TERMINATIONS, wilson_interval
from satavoid.scenario.blueprint import BlueprintError
from satavoid.scenario.store import build_all
from tests.conftest import make_params

CLASSICAL = ["rule_based", "impulsive", "no_action", "optimal"]


def _params(**eval_over):
    ev = {"controllers": CLASSICAL, "batch_size": 7, "row_group_rows": 500}
    ev.update(eval_over)
    return make_params({
        "env": {"max_steps": 40},
        "scenario": {"n_debris": [3, 8], "train": {"seed": 1, "episodes": 2},
                     "validation": {"seed": 2, "episodes": 2},
                     "eval": {"seed": 3, "episodes": 16}},
        "evaluation": ev,
    })


def _run(tmp, params, name="run", blueprints=None):
    bdir = blueprints or tmp / "bp"
    if blueprints is None:
        build_all(params, bdir, progress=False)
    out = tmp / name
    m = evaluate.run(params, blueprint_dir=bdir, models_dir=tmp / "models",
                     metrics_path=out / "metrics.json", episodes_path=out / "episodes.parquet",
                     telemetry_dir=out / "telemetry", headline_path=out / "headline.json",
                     cdm_dir=out / "cdm", log_mlflow=False, progress=False)
    return m, out


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("eval")
    p = _params()
    m1, a = _run(tmp, p, "a")
    m2, b = _run(tmp, p, "b", blueprints=tmp / "bp")
    return p, m1, a, b


def test_two_evaluations_are_identical(two_runs):
    _, _, a, b = two_runs
    assert (a / "metrics.json").read_bytes() == (b / "metrics.json").read_bytes()
    keys = [("controller", "ascending"), ("episode", "ascending"), ("step", "ascending")]
    ta = ds.dataset(a / "telemetry", partitioning="hive").to_table().sort_by(keys)
    tb = ds.dataset(b / "telemetry", partitioning="hive").to_table().sort_by(keys)
    assert ta.num_rows > 0 and ta.equals(tb)
    assert pd.read_parquet(a / "episodes.parquet").equals(pd.read_parquet(b / "episodes.parquet"))


def test_every_metric_is_recomputed_from_episodes_and_telemetry(two_runs):
    p, metrics, a, _ = two_runs
    eps = pd.read_parquet(a / "episodes.parquet")
    tel = ds.dataset(a / "telemetry", partitioning="hive").to_table().to_pandas()
    assert set(metrics) == set(CLASSICAL)
    for ctrl, m in metrics.items():
        e = eps[eps.controller == ctrl].sort_values("episode")
        t = tel[tel.controller == ctrl]
        g = t.groupby("episode")
        n = len(e)
        assert m["episodes"] == n == p.scenario.eval.episodes
        # per-episode rows agree with the per-step telemetry
        assert np.array_equal(g.size().to_numpy(), e.steps.to_numpy())
        assert np.allclose(g.reward.sum().to_numpy(), e.reward.to_numpy(), rtol=1e-12, atol=1e-9)
        for c in COMPONENTS:
            assert np.allclose(g[f"r_{c}"].sum().to_numpy(), e[f"r_{c}"].to_numpy(),
                               rtol=1e-12, atol=1e-9)
        assert np.allclose(g.dv_cum_mps.last().to_numpy(), e.delta_v_mps.to_numpy())
        assert np.allclose(g.dv_step_mps.sum().to_numpy(), e.delta_v_mps.to_numpy())
        assert np.allclose(g.d_min_m.min().to_numpy(), e.min_distance_m.to_numpy())
        fuel0 = p.scenario.agent_fuel_kg
        assert np.allclose(fuel0 - g.fuel_kg.last().to_numpy(), e.fuel_used_kg.to_numpy())
        coll = e.outcome == "collision"
        assert np.array_equal(e.collision_step[coll].to_numpy(), e.steps[coll].to_numpy())
        assert (e.collision_step[~coll] == -1).all()
        # the metrics are these rows' statistics
        counts = e.outcome.value_counts()
        assert m["terminations"] == {k: int(counts.get(k, 0)) for k in TERMINATIONS}
        assert m["collisions"] == int(coll.sum())
        assert m["success_rate"] == pytest.approx(1 - coll.mean(), abs=1e-12)
        assert m["collision_rate"] == pytest.approx(coll.mean(), abs=1e-12)
        lo, hi = wilson_interval(int((~coll).sum()), n)
        assert m["success_rate_ci95"] == pytest.approx([lo, hi], abs=1e-11)
        assert m["avg_reward"] == pytest.approx(t.reward.sum() / n, rel=1e-10)
        assert m["avg_steps"] == pytest.approx(len(t) / n, rel=1e-12)
        assert m["avg_delta_v_mps"] == pytest.approx(g.dv_step_mps.sum().mean(), rel=1e-10,
                                                     abs=1e-12)
        assert m["avg_min_distance_m"] == pytest.approx(g.d_min_m.min().mean(), rel=1e-10)
        assert m["fuel_used_kg"] == pytest.approx((fuel0 - g.fuel_kg.last()).mean(), rel=1e-9,
                                                  abs=1e-12)
        for c in COMPONENTS:
            assert m["reward_components"][c] == pytest.approx(t[f"r_{c}"].sum() / n,
                                                              rel=1e-10, abs=1e-9)
        assert m["reward_components"]["total"] == pytest.approx(m["avg_reward"], rel=1e-10)
        assert m["dv_bound_mps_mean"] == pytest.approx(e.dv_bound_mps.mean(), rel=1e-10)
    assert metrics["no_action"]["collisions"] == p.scenario.eval.episodes
    assert metrics["optimal"]["collisions"] == 0


def test_no_successful_controller_beats_the_bound(two_runs):
    _, _, a, _ = two_runs
    eps = pd.read_parquet(a / "episodes.parquet")
    ok = eps[eps.success]
    assert (ok.delta_v_mps >= ok.dv_bound_mps).all()


def test_missing_models_are_skipped_or_fatal(tmp_path):
    p = _params(controllers=["ppo", "no_action"], require_models=False)
    m, out = _run(tmp_path, p)
    assert set(m) == {"no_action"}
    strict = _params(controllers=["ppo", "no_action"])  # require_models: true by default
    with pytest.raises(FileNotFoundError, match="train_ppo"):
        _run(tmp_path, strict, "strict", blueprints=tmp_path / "bp")
    assert not (tmp_path / "strict").exists()  # nothing half-written


def test_bad_inputs_stop_cleanly(tmp_path):
    with pytest.raises(ConfigError, match="evaluation.controllers"):
        _params(controllers=["no_action", "magic"])
    p = _params(controllers=["no_action"])
    build_all(p, tmp_path / "bp", progress=False)
    man = tmp_path / "bp" / "manifest.json"
    d = json.loads(man.read_text())
    d["schema_version"] = 999
    man.write_text(json.dumps(d))
    with pytest.raises(BlueprintError, match="schema version"):
        _run(tmp_path, p, "x", blueprints=tmp_path / "bp")
    assert not (tmp_path / "x").exists()
    with pytest.raises(FileNotFoundError, match="build_blueprints"):
        _run(tmp_path, p, "y", blueprints=tmp_path / "nowhere")
