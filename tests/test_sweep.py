"""Sweeps (src/satavoid/sweep/): the sweep file, trial ids, Ray execution on a local
head + worker cluster, the PostgreSQL-backed MLflow server, retries, kills and statistics.

Everything runs on 127.0.0.1 and is stopped by the fixture that started it. Trials are tiny
(1,024 PPO steps, 8 eval episodes); the file takes a few minutes on 2 cores."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from satavoid.config import ConfigError
from satavoid.sweep import localcluster, runner, server, stats
from satavoid.sweep.spec import load_sweep
from satavoid.sweep.trial import ATTEMPTS, COMPLETE_TAG, TRIAL_TAG

RAY = str(Path(sys.executable).with_name("ray"))

BASE = {
    "profile": "smoke",
    "tle": {"offline": True},
    "scenario": {
        "n_debris": [2, 4],
        "max_debris": 4,
        "train": {"seed": 1001, "episodes": 8},
        "validation": {"seed": 2002, "episodes": 4},
        "eval": {"seed": 3003, "episodes": 8},
    },
    "env": {"max_steps": 60, "obs_debris": 4, "relative_slots": None},
    "training": {
        "eval_every_steps": 512,
        "validation_episodes": 2,
        "checkpoint_every_steps": 128,
        "curriculum": [
            {"name": "basic", "steps": 1024, "collision_probability": 1.0, "debris_radius_m": 100.0}
        ],
        "ppo": {
            "total_timesteps": 1024,
            "n_envs": 2,
            "n_steps": 64,
            "batch_size": 32,
            "n_epochs": 1,
            "net_arch": [16, 16],
        },
    },
    "evaluation": {"batch_size": 8},
}
GRID = {"training.ppo.learning_rate": [3.0e-4, 1.0e-3]}


def write_sweep(folder: Path, name: str = "tiny", **over) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "base.yaml").write_text(yaml.safe_dump(BASE))
    doc = {
        "name": name,
        "base_params": "base.yaml",
        "seeds": [0, 1],
        "grid": GRID,
        "controllers": ["ppo", "rule_based"],
        "bootstrap_reps": 200,
        "max_retries": 1,
        "out_dir": str(folder / "out"),
        "report_dir": str(folder / "report"),
    }
    doc.update(over)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def active_runs(uri: str, experiment: str = "satavoid-sweeps") -> list:
    from mlflow import MlflowClient

    c = MlflowClient(tracking_uri=uri)
    exp = c.get_experiment_by_name(experiment)
    return [] if exp is None else c.search_runs([exp.experiment_id], max_results=1000)


def _public_tmp(prefix: str) -> Path:
    """A short folder under /tmp that other users can traverse (PostgreSQL runs as
    `postgres` under root; Ray's socket paths must stay short)."""
    d = Path(tempfile.mkdtemp(prefix=prefix, dir="/tmp"))
    os.chmod(d, 0o755)
    return d


# --------------------------------------------------------------------------- services
@pytest.fixture(scope="module")
def tracking():
    try:
        server.pg_bin("initdb")
        server.pg_bin("pg_ctl")
    except server.ServerError as exc:
        pytest.skip(str(exc))
    d = _public_tmp("svtrk")
    try:
        state = server.start(d / "t")
        yield state
    finally:
        server.stop(d / "t")
        shutil.rmtree(d, ignore_errors=True)
    assert not server.pid_alive(state["mlflow_pid"])


@pytest.fixture(scope="module")
def cluster():
    """A Ray head (1 CPU) and a worker node (1 CPU) on 127.0.0.1, token-authenticated."""
    tmp = _public_tmp("rt")
    env = {
        **os.environ,
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    old = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN")}
    os.environ.update({k: env[k] for k in old})  # the driver (the test process) too
    port = server.free_port()
    address = f"127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    try:
        common = [
            "--num-cpus",
            "1",
            "--node-ip-address",
            "127.0.0.1",
            "--block",
            "--disable-usage-stats",
        ]
        procs.append(
            subprocess.Popen(
                [
                    RAY,
                    "start",
                    "--head",
                    "--port",
                    str(port),
                    "--include-dashboard=false",
                    "--temp-dir",
                    str(tmp),
                    *common,
                ],
                env=env,
                stdout=open(tmp / "head.log", "w"),
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )
        localcluster.wait_nodes(address, 1, env, timeout_s=60.0)
        procs.append(
            subprocess.Popen(
                [RAY, "start", "--address", address, *common],
                env=env,
                stdout=open(tmp / "worker.log", "w"),
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        )
        localcluster.wait_nodes(address, 2, env, timeout_s=60.0)
        yield {"address": address, "procs": procs, "tmp": tmp}
    finally:
        for p in reversed(procs):  # `ray start --block` stops its node's processes on SIGTERM
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.fixture(scope="module")
def first_sweep(tmp_path_factory, cluster, tracking):
    folder = tmp_path_factory.mktemp("sweep")
    path = write_sweep(folder)
    spec = load_sweep(path)
    res = runner.run_sweep(
        spec, address=cluster["address"], tracking_uri=tracking["uri"], progress=False
    )
    return spec, res, path


# --------------------------------------------------------------------------- cluster tests
def test_tiny_sweep_lands_in_the_server_with_tags(first_sweep, tracking):
    spec, res, _ = first_sweep
    assert len(spec.trials) == 4 and sorted(res.done) == sorted(t.trial_id for t in spec.trials)
    assert not res.failed and res.tracking_uri == tracking["uri"]
    runs = active_runs(tracking["uri"])
    parents = [r for r in runs if r.data.tags.get("sweep_role") == "parent"]
    children = [r for r in runs if TRIAL_TAG in r.data.tags]
    assert len(parents) == 1 and parents[0].info.run_id == res.parent_run_id
    assert parents[0].info.status == "FINISHED"
    assert len(children) == 4
    assert {r.data.tags[TRIAL_TAG] for r in children} == {t.trial_id for t in spec.trials}
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=tracking["uri"])
    for r in children:
        t = spec.trial(r.data.tags[TRIAL_TAG])
        tags = r.data.tags
        assert r.info.status == "FINISHED" and tags[COMPLETE_TAG] == "true"
        assert tags["mlflow.parentRunId"] == res.parent_run_id and tags["sweep"] == "tiny"
        assert tags["seed"] == str(t.seed) and tags["setting"] == t.setting
        assert tags["git_commit"]
        assert r.data.params["training.ppo.seed"] == str(t.seed)
        rec = json.loads((spec.out_dir / "results" / f"{t.trial_id}.json").read_text())
        assert r.data.metrics["ppo.success_rate"] == rec["metrics"]["ppo"]["success_rate"]
        arts = [a.path for a in client.list_artifacts(r.info.run_id, "model/ppo")]
        assert arts == ["model/ppo/model.zip"]
    # the records hold every metric the summary reads; the summary was written
    assert (spec.report_dir / "summary.md").exists()
    assert (spec.report_dir / "figures" / "sweep_iqm.png").stat().st_size > 10_000


def test_rerun_skips_finished_trials(first_sweep, tracking, cluster):
    spec, _, _ = first_sweep
    before = len(active_runs(tracking["uri"]))
    res = runner.run_sweep(
        spec, address=cluster["address"], tracking_uri=tracking["uri"], progress=False
    )
    assert sorted(res.skipped) == sorted(t.trial_id for t in spec.trials) and not res.done
    assert len(active_runs(tracking["uri"])) == before  # nothing logged twice


def test_killed_worker_reruns_the_trial_without_duplicate_runs(
    first_sweep, tracking, cluster, tmp_path
):
    from mlflow import MlflowClient

    spec0, _, _ = first_sweep
    # the first setting and seed of the first sweep, under another sweep name: another id,
    # the same params, so the same weights and metrics once it is done
    path = write_sweep(tmp_path, "killed", seeds=[0], grid={"training.ppo.learning_rate": [3.0e-4]})
    spec = load_sweep(path)
    (trial,) = spec.trials
    # a half-logged run of this trial, as an attempt killed while logging would leave it
    uri = tracking["uri"]
    client = MlflowClient(tracking_uri=uri)
    exp_id = client.get_experiment_by_name("satavoid-sweeps").experiment_id
    client.create_run(exp_id, tags={TRIAL_TAG: trial.trial_id, COMPLETE_TAG: "false"})

    import threading

    out: dict = {}
    th = threading.Thread(
        target=lambda: out.update(
            res=runner.run_sweep(spec, address=cluster["address"], tracking_uri=uri, progress=False)
        )
    )
    th.start()
    tdir = spec.out_dir / "trials" / trial.trial_id
    latest = tdir / "work" / "ppo" / "latest.json"
    t0 = time.monotonic()
    while not latest.exists():  # mid-training: after a resume checkpoint
        assert time.monotonic() - t0 < 120 and th.is_alive(), "trial never checkpointed"
        time.sleep(0.02)
    first = json.loads((tdir / ATTEMPTS).read_text().splitlines()[0])
    os.kill(first["pid"], signal.SIGKILL)
    th.join(timeout=240)
    assert not th.is_alive()
    res = out["res"]
    assert res.done == [trial.trial_id] and not res.failed
    attempts = [json.loads(x) for x in (tdir / ATTEMPTS).read_text().splitlines()]
    assert len(attempts) == 2 and attempts[1]["pid"] != first["pid"]
    mine = [r for r in active_runs(uri) if r.data.tags.get(TRIAL_TAG) == trial.trial_id]
    assert len(mine) == 1 and mine[0].data.tags[COMPLETE_TAG] == "true"
    assert mine[0].info.status == "FINISHED"
    rec = json.loads((spec.out_dir / "results" / f"{trial.trial_id}.json").read_text())
    ref_trial = next(t for t in spec0.trials if t.setting == trial.setting and t.seed == 0)
    ref = json.loads((spec0.out_dir / "results" / f"{ref_trial.trial_id}.json").read_text())
    assert rec["weights_sha256"] == ref["weights_sha256"]  # resumed == uninterrupted
    assert rec["metrics"] == ref["metrics"]


def test_failing_trial_is_retried_then_recorded_failed(tmp_path, cluster):
    path = write_sweep(tmp_path, "failing", max_retries=2)
    spec = load_sweep(path)
    bad = spec.trials[1].trial_id

    def trial_fn(payload):  # pickled by value to the workers
        import pathlib

        d = pathlib.Path(payload["out_dir"]) / "calls"
        d.mkdir(parents=True, exist_ok=True)
        with open(d / payload["trial_id"], "a") as fh:
            fh.write("call\n")
        if payload["trial_id"] == bad:
            raise RuntimeError("injected failure")
        return {
            "trial_id": payload["trial_id"],
            "setting": payload["setting"],
            "seed": payload["seed"],
            "status": "done",
            "metrics": {"ppo": {"success_rate": 0.25 + payload["seed"]}},
        }

    res = runner.run_sweep(
        spec, address=cluster["address"], log_mlflow=False, progress=False, trial_fn=trial_fn
    )
    assert res.failed == [bad] and len(res.done) == 3
    calls = {
        t.trial_id: len((spec.out_dir / "calls" / t.trial_id).read_text().splitlines())
        for t in spec.trials
    }
    assert calls[bad] == 3 and all(n == 1 for k, n in calls.items() if k != bad)
    rec = json.loads((spec.out_dir / "results" / f"{bad}.json").read_text())
    assert rec["status"] == "failed" and "injected failure" in rec["error"]
    summary = json.loads((spec.report_dir / "summary.json").read_text())
    assert summary["failed"] == [bad]
    assert "injected failure" in (spec.report_dir / "summary.md").read_text()
    # a rerun retries the failed trial only
    res2 = runner.run_sweep(
        spec, address=cluster["address"], log_mlflow=False, progress=False, trial_fn=trial_fn
    )
    assert res2.failed == [bad] and len(res2.skipped) == 3


def test_summary_only_from_records(first_sweep, tmp_path):
    import satavoid.sweep.cli  # noqa: F401  (registers `sweep`)
    from satavoid.cli import main

    spec, _, path = first_sweep
    rep = tmp_path / "rep"
    assert main(["sweep", str(path), "--summary-only", "--report-dir", str(rep)]) == 0
    rows = json.loads((rep / "summary.json").read_text())["rows"]
    recs = runner.read_records(spec)
    setting = spec.trials[0].setting
    vals = [
        r["metrics"]["ppo"]["avg_delta_v_mps"] for r in recs.values() if r["setting"] == setting
    ]
    row = next(
        r
        for r in rows
        if (r["setting"], r["controller"], r["metric"]) == (setting, "ppo", "avg_delta_v_mps")
    )
    assert row["n"] == 2 and row["mean"] == pytest.approx(np.mean(vals))
    assert row["worst"] == max(vals)
    assert (rep / "summary.csv").read_text().startswith(",".join(stats.COLUMNS))
    assert "\\begin{tabular}" in (rep / "summary.tex").read_text()


# --------------------------------------------------------------------------- no cluster
def test_unreachable_tracking_server_fails_fast_naming_the_uri(tmp_path):
    import satavoid.sweep.cli  # noqa: F401
    from satavoid.cli import main
    from satavoid.tracking import TrackingError

    path = write_sweep(tmp_path, "unreachable")
    spec = load_sweep(path)
    uri = f"http://127.0.0.1:{server.free_port()}"
    t0 = time.monotonic()
    with pytest.raises(TrackingError, match=uri.replace(".", r"\.")):
        runner.run_sweep(spec, tracking_uri=uri, progress=False)
    assert time.monotonic() - t0 < 30
    assert not (spec.out_dir / "trials").exists() and not (spec.out_dir / "results").exists()
    assert main(["sweep", str(path), "--tracking-uri", uri]) == 2


BAD = [
    ({"seeds": []}, "seeds"),
    ({"seeds": [0, 0]}, "seeds"),
    ({"seedz": [1]}, "seedz"),
    ({"name": "a b"}, "name"),
    ({"base_params": "missing.yaml"}, "base_params"),
    ({"grid": {"training.ppo.learnin_rate": [1e-3]}}, "training.ppo.learnin_rate"),
    ({"grid": {"training.ppo.learning_rate": -1.0}}, "grid.training.ppo.learning_rate"),
    ({"grid": {"training.ppo.learning_rate": ["fast"]}}, "training.ppo.learning_rate"),
    ({"algorithms": ["a2c"]}, "algorithms"),
    ({"controllers": ["rule_based"]}, "controllers"),
    ({"reference": "nobody"}, "reference"),
    ({"resources": {"num_cpus": 0}}, "resources.num_cpus"),
    ({"max_retries": -1}, "max_retries"),
    ({"eval_split": "train"}, "eval_split"),
    ({"settings": [{"name": "x"}], "grid": None, "seeds": [0]}, None),  # valid
    ({"grid": None, "settings": [{"name": "x", "set": {}}, {"name": "x", "set": {}}]}, "settings"),
    ({"grid": None, "settings": [{"name": "x", "sett": {}}]}, "settings.0.sett"),
]


@pytest.mark.parametrize(("over", "key"), BAD)
def test_bad_sweep_files_name_the_key(tmp_path, over, key):
    path = write_sweep(tmp_path, **over) if "name" not in over else None
    if path is None:  # a bad name cannot name the file
        path = write_sweep(tmp_path, "named")
        doc = yaml.safe_load(path.read_text())
        doc.update(over)
        path.write_text(yaml.safe_dump(doc))
    doc = yaml.safe_load(path.read_text())
    for k, v in list(doc.items()):
        if v is None:
            del doc[k]
    path.write_text(yaml.safe_dump(doc))
    if key is None:
        assert len(load_sweep(path).trials) == 1
        return
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    assert key in str(err.value)


def test_trial_ids_are_deterministic_and_distinct(tmp_path):
    a = load_sweep(write_sweep(tmp_path / "a"))
    b = load_sweep(write_sweep(tmp_path / "b"))  # same content, another folder
    assert [t.trial_id for t in a.trials] == [t.trial_id for t in b.trials]
    assert len({t.trial_id for t in a.trials}) == 4
    c = load_sweep(write_sweep(tmp_path / "c", name="other"))
    assert not {t.trial_id for t in a.trials} & {t.trial_id for t in c.trials}
    for t in a.trials:
        p = t.params()
        assert p.training.ppo.seed == p.training.dqn.seed == t.seed
        assert p.training.ppo.learning_rate == t.overrides["training.ppo.learning_rate"]
        assert p.tracking.tracking_uri is None and not p.risk.cdm.write


def test_committed_sweep_files_load():
    root = Path(__file__).resolve().parents[1]
    smoke = load_sweep(root / "sweeps" / "smoke.yaml")
    assert len(smoke.trials) == 4 and len(smoke.settings) == 2 and smoke.seeds == (0, 1)
    paper = load_sweep(root / "sweeps" / "paper-seeds.yaml")
    assert len(paper.trials) == 5 and paper.algorithms == ("ppo",)
    assert {"ppo", "rule_based"} <= set(paper.controllers) and paper.seeds[0] == 7
    assert paper.trials[0].params().profile == "paper"
    assert paper.trials[0].params().training.ppo.threat_gate == 2.0  # the defaults
    recipe = load_sweep(root / "sweeps" / "paper-recipe-seeds.yaml")
    assert recipe.seeds == paper.seeds and recipe.controllers == paper.controllers
    p = recipe.trials[0].params()
    c = p.training.ppo
    assert (c.threat_gate, c.action_scale, c.urgency_tca_s, c.encounter_plane) == (
        None,
        1.0,
        None,
        False,
    )  # the paper's head
    assert p.training.curriculum[-1].debris_radius_m == 100.0 and p.profile == "paper"
    assert not {t.trial_id for t in recipe.trials} & {t.trial_id for t in paper.trials}


# --------------------------------------------------------------------------- statistics
def test_iqm_and_probability_of_improvement_by_hand():
    assert stats.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert stats.iqm(np.array([0.0, 1.0, 1.0, 1.0, 100.0])) == pytest.approx(1.0)
    assert stats.probability_of_improvement(np.array([5.0, 6.0]), np.array([1.0, 2.0, 3.0])) == 1.0
    assert stats.probability_of_improvement(np.array([1.0, 2.0]), np.array([5.0, 6.0])) == 0.0
    assert stats.probability_of_improvement(np.array([1.0, 3.0]), np.array([2.0, 2.0])) == 0.5
    assert stats.probability_of_improvement(np.array([2.0]), np.array([2.0])) == 0.5
    rng = np.random.default_rng(0)
    lo, hi = stats.bootstrap_ci(np.array([1.0, 2.0, 3.0, 4.0]), "mean", 2000, rng)
    assert 1.0 <= lo < 2.5 < hi <= 4.0
    assert stats.poi_ci(np.array([5.0, 6.0]), np.array([1.0, 2.0]), 500, rng) == (1.0, 1.0)


def test_seed_stats_known_cases():
    # two seeds: the resampled means are 1, 2, 3 with chances 1/4, 1/2, 1/4, so the 95 %
    # percentile interval is [1, 3]; a 25 % trim of two values cuts none (IQM = mean)
    st = stats.seed_stats(np.array([1.0, 3.0]), [7, 8], False, 4000, 1)
    assert (st["mean"], st["mean_lo"], st["mean_hi"]) == (2.0, 1.0, 3.0)
    assert (st["iqm"], st["iqm_lo"], st["iqm_hi"]) == (2.0, 1.0, 3.0)
    assert (st["worst"], st["worst_seed"]) == (1.0, 7)
    assert (stats.seed_stats(np.array([1.0, 3.0]), [7, 8], True, 10, 1)["worst_seed"]) == 8
    flat = stats.seed_stats(np.full(5, 0.25), range(5), False, 100, 1)
    assert flat["mean_lo"] == flat["mean_hi"] == flat["iqm_lo"] == flat["iqm_hi"] == 0.25
    # many seeds: the mean's interval is the normal one, mean +- 1.96 sd / sqrt(n)
    x = np.arange(100.0)
    st = stats.seed_stats(x, range(100), False, 20000, 3)
    half = 1.96 * x.std() / 10.0
    assert st["mean_lo"] == pytest.approx(49.5 - half, abs=0.35)
    assert st["mean_hi"] == pytest.approx(49.5 + half, abs=0.35)
    assert st["iqm"] == pytest.approx(49.5) and st["iqm_lo"] < 49.5 < st["iqm_hi"]


def test_summary_rows_against_hand_computation():
    def rec(setting, seed, ppo_sr, ppo_dv, rb_sr=0.5, rb_dv=10.0):
        return {
            "setting": setting,
            "seed": seed,
            "status": "done",
            "metrics": {
                "ppo": {"success_rate": ppo_sr, "avg_delta_v_mps": ppo_dv},
                "rule_based": {"success_rate": rb_sr, "avg_delta_v_mps": rb_dv},
            },
        }

    recs = [
        rec("a", s, sr, dv)
        for s, sr, dv in [(0, 0.9, 1.0), (1, 0.8, 2.0), (2, 1.0, 3.0), (3, 0.7, 4.0)]
    ]
    recs += [rec("b", s, 0.1, 20.0 + s) for s in range(4)]
    recs.append({"setting": "a", "seed": 9, "status": "failed", "error": "x"})
    rows = stats.summarize(
        recs, ("ppo",), ("success_rate", "avg_delta_v_mps"), "rule_based", reps=300
    )
    get = {(r["setting"], r["controller"], r["metric"]): r for r in rows}
    a_sr = get[("a", "ppo", "success_rate")]
    assert a_sr["n"] == 4 and a_sr["mean"] == pytest.approx(0.85)
    assert a_sr["iqm"] == pytest.approx(0.85)  # middle two of 0.7, 0.8, 0.9, 1.0
    assert a_sr["worst"] == 0.7 and a_sr["worst_seed"] == 3
    assert a_sr["poi"] == 1.0 and a_sr["reference"] == "rule_based"
    assert a_sr["iqm_lo"] <= a_sr["iqm"] <= a_sr["iqm_hi"]
    a_dv = get[("a", "ppo", "avg_delta_v_mps")]  # lower is better
    assert a_dv["worst"] == 4.0 and a_dv["poi"] == 1.0
    b = get[("b", "ppo", "success_rate")]
    assert b["poi"] == 0.0 and get[("b", "ppo", "avg_delta_v_mps")]["poi"] == 0.0
    assert get[("a", "rule_based", "success_rate")]["mean"] == 0.5
    # against a setting instead of a controller
    rows = stats.summarize(recs, ("ppo",), ("success_rate",), "b", reps=300)
    a = next(r for r in rows if r["setting"] == "a")
    assert a["poi"] == 1.0 and a["reference"] == "b/ppo"


def _scored_records(spec, rng_seed=5):
    rng = np.random.default_rng(rng_seed)
    return {
        t.trial_id: {
            "trial_id": t.trial_id,
            "setting": t.setting,
            "seed": t.seed,
            "status": "done",
            "metrics": {
                c: {"success_rate": float(rng.uniform()), "avg_delta_v_mps": float(rng.uniform())}
                for c in ("ppo", "rule_based", "no_action")
            },
        }
        for t in spec.trials
    }


def test_a_rows_interval_does_not_depend_on_the_other_rows():
    recs = [
        {
            "setting": st,
            "seed": s,
            "status": "done",
            "metrics": {
                "ppo": {"success_rate": v, "avg_delta_v_mps": 10 * v},
                "rule_based": {"success_rate": 0.5, "avg_delta_v_mps": 3.0},
            },
        }
        for st, vals in (("a", (0.9, 0.2, 0.6, 0.7, 0.1)), ("b", (0.3, 0.8, 0.4, 0.95, 0.5)))
        for s, v in enumerate(vals)
    ]
    both = stats.summarize(recs, ("ppo",), ("success_rate", "avg_delta_v_mps"), "rule_based", 500)
    key = ("b", "ppo", "success_rate")
    row = next(r for r in both if (r["setting"], r["controller"], r["metric"]) == key)
    assert row["mean_lo"] < row["mean"] < row["mean_hi"] and row["poi_lo"] < row["poi_hi"]
    alone = stats.summarize(
        [r for r in recs if r["setting"] == "b"], ("ppo",), ("success_rate",), "rule_based", 500
    )
    reordered = stats.summarize(
        recs[::-1], ("ppo",), ("avg_delta_v_mps", "success_rate"), "rule_based", 500
    )
    for rows in (alone, reordered):
        other = next(r for r in rows if (r["setting"], r["controller"], r["metric"]) == key)
        assert other == row  # every interval too, not just the points


def test_summary_only_recomputes_from_the_kept_records_when_the_trials_are_gone(tmp_path):
    import satavoid.sweep.cli  # noqa: F401  (registers `sweep`)
    from satavoid.cli import main

    path = write_sweep(tmp_path)
    spec = load_sweep(path)
    recs = _scored_records(spec)
    stats.write_summary(spec, recs)
    first = {f: (spec.report_dir / f).read_bytes() for f in ("summary.json", "summary.md")}
    kept = json.loads(first["summary.json"])["records"]
    assert len(kept) == len(spec.trials)
    assert all(set(r["metrics"]) == {"ppo", "rule_based"} for r in kept)  # what it summarises
    assert not runner.results_dir(spec).exists()
    assert main(["sweep", str(path), "--summary-only"]) == 0
    assert {f: (spec.report_dir / f).read_bytes() for f in first} == first
    # a trial record on disk wins over the kept one
    t = spec.trials[0]
    runner.results_dir(spec).mkdir(parents=True)
    new = {
        **recs[t.trial_id],
        "metrics": {
            c: {"success_rate": 0.0, "avg_delta_v_mps": 9.0} for c in ("ppo", "rule_based")
        },
    }
    (runner.results_dir(spec) / f"{t.trial_id}.json").write_text(json.dumps(new))
    assert main(["sweep", str(path), "--summary-only"]) == 0
    rows = json.loads((spec.report_dir / "summary.json").read_text())["rows"]
    row = next(
        r
        for r in rows
        if (r["setting"], r["controller"], r["metric"]) == (t.setting, "ppo", "avg_delta_v_mps")
    )
    assert row["worst"] == 9.0 and row["worst_seed"] == t.seed
    # another sweep's summary is not read
    shutil.rmtree(runner.results_dir(spec))
    doc = json.loads((spec.report_dir / "summary.json").read_text())
    (spec.report_dir / "summary.json").write_text(json.dumps({**doc, "sweep": "other"}))
    assert main(["sweep", str(path), "--summary-only"]) == 1


def _fake_trial(payload):
    return {
        "trial_id": payload["trial_id"],
        "setting": payload["setting"],
        "seed": payload["seed"],
        "status": "done",
        "metrics": {"ppo": {"success_rate": 0.5}, "rule_based": {"success_rate": 0.25}},
        "pid": __import__("os").getpid(),
    }


def test_local_embedded_ray_without_an_address(tmp_path):
    import ray

    spec = load_sweep(write_sweep(tmp_path, "local"))
    res = runner.run_sweep(spec, num_cpus=1, log_mlflow=False, progress=False, trial_fn=_fake_trial)
    assert len(res.done) == 4 and not res.failed
    assert not ray.is_initialized()  # the sweep stopped the Ray it started
    pids = {r["pid"] for r in runner.read_records(spec).values()}
    assert os.getpid() not in pids  # the trials ran in Ray workers
