"""The report stage on synthetic, contract-conforming inputs (no simulator needed)."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from satavoid.reporting import figures, report, synthetic, tables
from tests.conftest import make_params

TABLES = ("performance", "terminations", "reward_components", "risk", "paper_comparison")
CONTROLLERS = ("ppo", "rule_based", "impulsive", "no_action", "optimal")  # no DQN


def _read_csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, float_precision="round_trip")


@pytest.fixture(scope="module")
def params():
    return make_params({"report": {"dpi": 150, "sample_episodes": 2}})


@pytest.fixture(scope="module")
def no_dqn(tmp_path_factory, params):
    """Five controllers (DQN missing), 20 episodes x <= 50 steps, PPO training logs only."""
    root = tmp_path_factory.mktemp("no_dqn")
    synthetic.write_synthetic_inputs(root, params, controllers=CONTROLLERS, episodes=20,
                                     max_steps=50, training_logs=("ppo",))
    result = report.run(params, root=root, commit="0123abc")
    return root, result


@pytest.fixture(scope="module")
def with_dqn_no_logs(tmp_path_factory, params):
    """DQN present (two-panel min-distance figure), no models/ folder at all."""
    root = tmp_path_factory.mktemp("with_dqn")
    synthetic.write_synthetic_inputs(root, params, controllers=("ppo", "dqn", "no_action"),
                                     episodes=12, max_steps=40, training_logs=())
    assert not (root / "models").exists()
    result = report.run(params, root=root, commit="0123abc")
    return root, result


def _assert_outputs(out: Path) -> None:
    for name in TABLES:
        for ext in ("md", "tex", "csv"):
            p = out / "tables" / f"{name}.{ext}"
            assert p.is_file() and p.stat().st_size > 0, p
    for name in figures.FIGURES:
        png = out / "figures" / f"{name}.png"
        svg = out / "figures" / f"{name}.svg"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
        assert "<svg" in svg.read_text()[:2000], svg
    assert (out / "README.md").is_file()
    assert not list(out.rglob("*.tmp")), "temporary files left behind"


def test_every_output_exists(no_dqn):
    root, result = no_dqn
    out = root / "reports"
    _assert_outputs(out)
    assert set(result.figures) == set(figures.FIGURES)
    assert set(result.tables) == set(TABLES)
    for rel in ("plots/success.csv", "plots/cumulative_dv.csv", "plots/min_distance.csv",
                "plots/cumulative_dv/ppo.csv", "plots/min_distance/no_action.csv"):
        assert (out / rel).is_file(), rel
    cum = _read_csv(out / "plots" / "cumulative_dv.csv")
    assert {"step", "controller", "dv_mean_mps"} <= set(cum.columns)
    assert set(cum["controller"]) == set(CONTROLLERS)
    assert not any("rendering failed" in n for n in result.notes), result.notes


def test_png_resolution_follows_params(no_dqn):
    from PIL import Image

    root, _ = no_dqn
    with Image.open(root / "reports" / "figures" / "success_collision_rates.png") as im:
        dpi = im.info.get("dpi", (0, 0))[0]
    assert round(dpi) == 150


def test_tables_equal_metrics(no_dqn):
    root, _ = no_dqn
    metrics = json.loads((root / "reports" / "metrics.json").read_text())
    perf = _read_csv(root / "reports" / "tables" / "performance.csv").set_index("controller")
    assert list(perf.index) == [k for k in CONTROLLERS if k in metrics]
    for key, m in metrics.items():
        row = perf.loc[key]
        assert row["name"] == tables.display_name(key)
        for col in ("episodes", "collisions"):
            assert int(row[col]) == m[col]
        for col in ("collision_rate", "success_rate", "avg_reward", "avg_steps",
                    "avg_delta_v_mps", "avg_min_distance_m", "fuel_used_kg",
                    "dv_bound_mps_mean"):
            assert row[col] == m[col], (key, col)
        assert row["success_rate_ci95_lo"] == m["success_rate_ci95"][0]
        assert row["success_rate_ci95_hi"] == m["success_rate_ci95"][1]
        if m["dv_efficiency"] is None:
            assert np.isnan(row["dv_efficiency"])
        else:
            assert row["dv_efficiency"] == m["dv_efficiency"]
    term = _read_csv(root / "reports" / "tables" / "terminations.csv").set_index("controller")
    rew = _read_csv(root / "reports" / "tables" / "reward_components.csv").set_index("controller")
    for key, m in metrics.items():
        for o, n in m["terminations"].items():
            assert int(term.loc[key, o]) == n
        assert sum(m["terminations"].values()) == m["episodes"]
        for c, v in m["reward_components"].items():
            assert rew.loc[key, c] == v, (key, c)
    comp = _read_csv(root / "reports" / "tables" / "paper_comparison.csv")
    assert "optimal" not in set(comp["controller"])  # not in the paper
    ppo = comp[comp["controller"] == "ppo"].set_index("metric")
    assert ppo.loc["success_rate", "ours"] == metrics["ppo"]["success_rate"]
    assert ppo.loc["success_rate", "paper"] == 0.975
    assert ppo.loc["avg_delta_v_mps", "paper"] == 888.410
    assert ppo.loc["terminations.fuel_depleted", "paper"] == 0.005
    assert ppo.loc["avg_steps", "difference"] == pytest.approx(
        metrics["ppo"]["avg_steps"] - 976.20)


def test_markdown_and_latex_are_formatted(no_dqn):
    root, _ = no_dqn
    md = (root / "reports" / "tables" / "performance.md").read_text()
    tex = (root / "reports" / "tables" / "performance.tex").read_text()
    assert "| PPO |" in md and "%" in md
    assert "\\toprule" in tex and "\\bottomrule" in tex and "\\%" in tex
    assert "DQN" not in md
    header = next(line for line in md.splitlines() if line.startswith("| Controller"))
    sep = md.splitlines()[md.splitlines().index(header) + 1]
    assert header.count("|") == sep.count("|")


def test_missing_dqn_is_noted_not_fatal(no_dqn):
    root, result = no_dqn
    readme = (root / "reports" / "README.md").read_text()
    assert any("DQN (`dqn`)" in n for n in result.notes)
    assert "DQN (`dqn`) is listed in params.evaluation.controllers but absent" in readme
    perf = _read_csv(root / "reports" / "tables" / "performance.csv")
    assert "dqn" not in set(perf["controller"])
    # DQN's training log is missing too: a placeholder panel, noted
    assert "models/dqn/progress.csv missing" in readme


def test_readme_indexes_everything(no_dqn, params):
    root, _ = no_dqn
    readme = (root / "reports" / "README.md").read_text()
    assert "git commit: `0123abc`" in readme
    assert f"params hash: `{params.hash()}`" in readme
    assert "Success rate = share of episodes without a collision" in readme
    for name in figures.FIGURES:
        assert f"(figures/{name}.png)" in readme
        assert (root / "reports" / f"figures/{name}.png").is_file()
    for name in TABLES:
        assert f"(tables/{name}.csv)" in readme
    assert "| No-action |" in readme  # the Markdown tables are embedded


def test_degenerate_kde_falls_back(no_dqn):
    _, result = no_dqn
    assert any("reward_dv_kde: no KDE for No-action" in n for n in result.notes)
    assert any(n.startswith("dv_vs_bound:") and "No-action 20" in n for n in result.notes)


def test_dqn_present_and_no_training_logs(with_dqn_no_logs):
    root, result = with_dqn_no_logs
    out = root / "reports"
    _assert_outputs(out)
    assert not any("rendering failed" in n for n in result.notes), result.notes
    readme = (out / "README.md").read_text()
    assert "models/ppo/progress.csv missing" in readme
    assert "models/dqn/validation.csv missing" in readme
    perf = _read_csv(out / "tables" / "performance.csv")
    assert list(perf["controller"]) == ["ppo", "dqn", "no_action"]


def test_only_metrics_json(tmp_path, params):
    """No episodes, no telemetry, no training logs: every figure is a placeholder."""
    synthetic.write_synthetic_inputs(tmp_path, params, controllers=("ppo", "no_action"),
                                     episodes=4, max_steps=30, training_logs=())
    shutil.rmtree(tmp_path / "data")
    result = report.run(params, root=tmp_path, commit="x")
    _assert_outputs(tmp_path / "reports")
    readme = result.readme.read_text()
    assert "no telemetry" in readme and "episodes.parquet` not found" in readme
    assert not any("rendering failed" in n for n in result.notes), result.notes


def test_report_is_deterministic(no_dqn, params, tmp_path):
    """Same inputs, same bytes: tables, and figures (PNG and SVG) rendered a second time."""
    root, _ = no_dqn
    first = root / "reports"
    metrics = report.load_metrics(first / "metrics.json")
    episodes = report.load_episodes(root / "data" / "eval" / "episodes.parquet", [])
    for t in tables.build_tables(metrics):
        for p in t.write(tmp_path / "tables"):
            assert p.read_bytes() == (first / "tables" / p.name).read_bytes(), p.name
    ctx = figures.FigureContext(params=params, out_dir=tmp_path / "figures", metrics=metrics,
                                episodes=episodes, telemetry=figures.Telemetry(
                                    root / "data" / "telemetry"),
                                models_dir=root / "models", plots_dir=tmp_path / "plots")
    out = figures.render_all(ctx, ["cumulative_dv", "avoidance_sample", "reward_dv_kde"])
    for paths in out.values():
        for p in paths:
            assert p.read_bytes() == (first / "figures" / p.name).read_bytes(), p.name
    again = (tmp_path / "plots" / "cumulative_dv.csv").read_bytes()
    assert again == (first / "plots" / "cumulative_dv.csv").read_bytes()


def test_mlflow_artifacts_logged(no_dqn, tmp_path):
    import mlflow
    from mlflow.tracking import MlflowClient

    root, _ = no_dqn
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    mlflow.set_tracking_uri(uri)
    exp = mlflow.create_experiment("report-test", artifact_location=(tmp_path / "art").as_uri())
    with mlflow.start_run(experiment_id=exp) as run:
        pass
    run_file = tmp_path / "mlflow_eval_run.json"
    run_file.write_text(json.dumps({"run_id": run.info.run_id, "tracking_uri": uri}))
    out = root / "reports"
    ok = report.log_to_mlflow(run_file, {"report/tables": out / "tables",
                                         "report/figures": out / "figures",
                                         "report": out / "README.md"})
    assert ok
    client = MlflowClient(tracking_uri=uri)
    names = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "report/tables")}
    assert {f"{t}.csv" for t in TABLES} <= names
    figs = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "report/figures")}
    assert "min_distance.png" in figs and "min_distance.svg" in figs


def test_mlflow_unreachable_only_warns(no_dqn, tmp_path):
    root, _ = no_dqn
    run_file = tmp_path / "mlflow_eval_run.json"
    run_file.write_text(json.dumps({"run_id": "0" * 32,
                                    "tracking_uri": "http://127.0.0.1:9"}))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ok = report.log_to_mlflow(run_file, {"report": root / "reports" / "README.md"})
    assert ok is False
    assert any("could not log artifacts to MLflow" in str(w.message) for w in caught)
    assert report.log_to_mlflow(tmp_path / "absent.json", {}) is False


def test_synthetic_inputs_follow_the_contract(no_dqn):
    root, _ = no_dqn
    eps = pd.read_parquet(root / "data" / "eval" / "episodes.parquet")
    assert list(eps.columns) == list(report.EPISODE_COLUMNS)
    comps = [c for c in eps.columns if c.startswith("r_")]
    np.testing.assert_allclose(eps[comps].sum(axis=1), eps["reward"], rtol=1e-9, atol=1e-6)
    assert set(eps["outcome"]) <= {"success", "collision", "fuel_depleted", "timeout"}
    assert (eps["success"] == (eps["outcome"] != "collision")).all()
    assert ((eps["collision_step"] == -1) == eps["success"]).all()
    tel = figures.Telemetry(root / "data" / "telemetry")
    assert tel.controllers() == list(CONTROLLERS)
    df = tel.read("ppo", ["episode", "step", "dv_cum_mps", "d_min_episode_m"])
    steps = df.groupby("episode")["step"].max()
    ppo = eps[eps["controller"] == "ppo"].set_index("episode")
    assert (steps == ppo.loc[steps.index, "steps"]).all()
    last = df.sort_values("step").groupby("episode").last()
    np.testing.assert_allclose(last["dv_cum_mps"], ppo.loc[last.index, "delta_v_mps"])
    np.testing.assert_allclose(last["d_min_episode_m"], ppo.loc[last.index, "min_distance_m"])


def test_held_matrix_holds_last_value():
    ep = np.array([0, 0, 0, 1])
    st = np.array([1, 2, 3, 1])
    val = np.array([1.0, 2.0, 3.0, 5.0])
    m = figures._held_matrix(ep, st, val)
    assert m.tolist() == [[1.0, 2.0, 3.0], [5.0, 5.0, 5.0]]


def test_sample_picks():
    eps = pd.DataFrame({
        "controller": ["ppo", "ppo", "ppo", "no_action", "no_action", "no_action"],
        "episode": [0, 1, 2, 0, 1, 2],
        "outcome": ["success", "success", "collision", "collision", "success", "collision"],
        "success": [True, True, False, False, True, False],
        "min_distance_m": [900.0, 100.0, 10.0, 5.0, 3000.0, 8.0],
    })
    # episode 1 has the smallest distance, but no-action survived it: no threat
    assert figures.pick_avoidance_episode(eps) == ("ppo", 0)
    assert figures.pick_collision_episode(eps, prefer_episode=0) == ("no_action", 0)
    assert figures.pick_collision_episode(eps.iloc[:2]) is None
    assert figures.pick_avoidance_episode(eps.iloc[:0]) is None


def test_formatting():
    assert tables.fmt_md(0.975, "rate") == "97.50%"
    assert tables.fmt_md(None, "f2") == "—"
    assert tables.fmt_md(float("nan"), "f2") == "—"
    assert tables.fmt_md(3.47e7, "sci") == "3.47e7"
    assert tables.fmt_tex(3.47e7, "sci") == "$3.47\\times10^{7}$"
    assert tables.fmt_tex(1428.59, "f2") == "1{,}428.59"
    assert tables.fmt_md(-0.095, "pp") == "-9.50 pp"
    assert tables.order_controllers(["optimal", "zeta", "ppo"]) == ["ppo", "optimal", "zeta"]
