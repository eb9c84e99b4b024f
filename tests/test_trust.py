"""Trust (issue 14): nothing lost when tracking fails, no stale pointer to an old MLflow run,
no run left RUNNING, models checked against the params, paths from the project root, no stale
temporary output, usual file modes, and DVC never hashing caches."""

from __future__ import annotations

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback

from satavoid.config import REPO_ROOT, load_params
from satavoid.controllers.learned import SB3Policy
from satavoid.controllers.model_spec import SPEC_FILE, ModelSpecError, check_model, read_spec
from satavoid.evaluation import evaluate
from satavoid.fileio import FILE_MODE, atomic_write_text, remove_stale, replace_path
from satavoid.scenario.store import build_all
from satavoid.tracking import TrackingError, check_tracking
from satavoid.training import dqn, ppo
from tests.conftest import make_params
from tests.test_training import tiny_params

PY = sys.executable
DVC = str(Path(PY).with_name("dvc"))


# --------------------------------------------------------------------------- 1. dvc status
@pytest.mark.parametrize("rel", [
    "src/satavoid/astro/__pycache__/dynamics._accel-84.py311.nbi",
    "src/satavoid/astro/__pycache__/dynamics._accel-84.py311.1.nbc",
    "src/satavoid/env/__pycache__/core.cpython-311.pyc",
])
def test_dvc_ignores_bytecode_and_numba_caches(rel):
    """Stage dependencies are source folders: their caches must not enter the hashes."""
    out = subprocess.run([DVC, "check-ignore", rel], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, f"DVC would hash {rel}: {out.stdout}{out.stderr}"


def test_source_folder_hash_ignores_caches(tmp_path):
    """The dir hash DVC records for src/satavoid/astro counts the tracked sources only."""
    code = textwrap.dedent("""
        import json, sys
        from dvc.repo import Repo
        repo = Repo(".")
        for stage in repo.index.stages:
            for dep in stage.deps:
                if dep.def_path == "src/satavoid/astro":
                    dep.save()
                    print(json.dumps(dep.meta.nfiles))
                    sys.exit(0)
    """)
    # make sure the caches exist before hashing
    subprocess.run([PY, "-c", "import satavoid.env.core, satavoid.astro.dynamics"],
                   cwd=REPO_ROOT, check=True, timeout=300)
    out = subprocess.run([PY, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                         timeout=300, check=True)
    tracked = subprocess.run(["git", "ls-files", "src/satavoid/astro"], cwd=REPO_ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    assert int(out.stdout.strip()) == len(tracked)


# --------------------------------------------------------------------------- 2. tracking
class _SilentServer:
    """Accepts TCP connections on 127.0.0.1 and never answers (a hung tracking server)."""

    def __init__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.port = self.sock.getsockname()[1]
        self.conns: list[socket.socket] = []
        self.stop = False
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        self.sock.settimeout(0.2)
        while not self.stop:
            try:
                c, _ = self.sock.accept()
                self.conns.append(c)
            except OSError:
                continue

    def close(self):
        self.stop = True
        self.thread.join(2)
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.fixture
def silent_server():
    s = _SilentServer()
    yield s
    s.close()


def _previous_model(out: Path) -> bytes:
    out.mkdir(parents=True)
    (out / "model.zip").write_bytes(b"the previous model")
    return (out / "model.zip").read_bytes()


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_unreachable_tracking_fails_fast_and_keeps_the_model(tmp_path, silent_server, algo):
    params = tiny_params(tmp_path)
    params = make_params({**params.model_dump(mode="json"),
                          "tracking": {"tracking_uri": f"http://127.0.0.1:{silent_server.port}",
                                       "timeout_s": 2.0}})
    out = tmp_path / "models" / algo
    before = _previous_model(out)
    t0 = time.monotonic()
    with pytest.raises(TrackingError, match="tracking.tracking_uri"):
        {"ppo": ppo, "dqn": dqn}[algo].train(params, out_dir=out, work_dir=tmp_path / "w",
                                              verbose=False)
    assert time.monotonic() - t0 < 8.0
    assert (out / "model.zip").read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["model.zip"]


@pytest.mark.parametrize("uri", ["sqlite:////proc/satavoid-mlflow.db",
                                 "sqlite:////nonexistent-folder/mlflow.db"])
def test_unwritable_sqlite_store_fails_at_once(tmp_path, uri):
    params = make_params({"tracking": {"tracking_uri": uri, "timeout_s": 5.0}})
    t0 = time.monotonic()
    with pytest.raises(TrackingError, match=r"tracking\.tracking_uri"):
        check_tracking(params)
    assert time.monotonic() - t0 < 5.0


def test_refused_http_store_names_the_uri():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    params = make_params({"tracking": {"tracking_uri": f"http://127.0.0.1:{port}"}})
    with pytest.raises(TrackingError, match=f"127.0.0.1:{port}"):
        check_tracking(params)


def test_usable_sqlite_store_passes(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    assert check_tracking(make_params({"tracking": {"tracking_uri": uri}})) == uri


def test_new_sqlite_store_is_given_time_to_create_its_schema(tmp_path):
    """Creating a store (MLflow's schema migrations) takes seconds, more on a loaded machine:
    a new sqlite file gets NEW_SQLITE_STORE_S whatever timeout_s says (without it, 0.5 s)."""
    uri = f"sqlite:///{tmp_path}/fresh.db"
    params = make_params({"tracking": {"tracking_uri": uri, "timeout_s": 0.01}})
    assert check_tracking(params) == uri
    assert (tmp_path / "fresh.db").is_file()


class _Boom(BaseCallback):
    def __init__(self, at: int):
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            raise RuntimeError("boom")
        return True


def test_training_failure_keeps_previous_model_and_marks_run_failed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    params = tiny_params(tmp_path)
    out = tmp_path / "models" / "ppo"
    before = _previous_model(out)
    with pytest.raises(RuntimeError, match="boom"):
        ppo.train(params, out_dir=out, work_dir=tmp_path / "w", verbose=False,
                  callbacks=[_Boom(200)])
    assert (out / "model.zip").read_bytes() == before
    assert not list(tmp_path.joinpath("models").glob(".ppo*")), "temporary output left"
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{tmp_path}/mlflow.db")
    exp = client.get_experiment_by_name(params.tracking.experiment_name)
    runs = client.search_runs([exp.experiment_id])
    assert [r.info.status for r in runs] == ["FAILED"]


_RUN_SCRIPT = """
import sys, time
from satavoid.config import parse_params
from satavoid.tracking import start_run
p = parse_params({"tracking": {"tracking_uri": sys.argv[1]}})
with start_run(p, stage="train_ppo") as run:
    print(run.info.run_id, flush=True)
    time.sleep(120)
"""


def _default_signals() -> None:
    # a test runner started in the background (nohup, `&` without job control) passes SIGINT
    # on ignored, and Python then installs no KeyboardInterrupt handler: give the child the
    # default disposition, as an interactive shell would
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_run_process(uri: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([PY, "-c", _RUN_SCRIPT, uri], stdout=subprocess.PIPE, text=True,
                            preexec_fn=_default_signals)
    run_id = proc.stdout.readline().strip()
    assert run_id, "the child did not start its run"
    return proc, run_id


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_run_interrupted_by_signal_is_failed(tmp_path, sig):
    import mlflow

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    proc, run_id = _start_run_process(uri)
    proc.send_signal(sig)
    proc.wait(60)
    assert mlflow.MlflowClient(uri).get_run(run_id).info.status == "FAILED"


def test_run_of_a_killed_process_is_failed_by_the_next_run(tmp_path):
    import mlflow

    from satavoid.tracking import start_run

    uri = f"sqlite:///{tmp_path}/mlflow.db"
    proc, run_id = _start_run_process(uri)
    proc.kill()  # SIGKILL: nothing in the child can react
    proc.wait(60)
    client = mlflow.MlflowClient(uri)
    assert client.get_run(run_id).info.status == "RUNNING"
    with start_run(make_params({"tracking": {"tracking_uri": uri}}), stage="train_ppo"):
        pass
    assert client.get_run(run_id).info.status == "FAILED"


# --------------------------------------------------------------------------- evaluate
CLASSICAL = ["no_action", "impulsive"]


def _eval_params(root: Path, **ev):
    e = {"controllers": CLASSICAL, "batch_size": 8}
    e.update(ev)
    p = make_params({
        "env": {"max_steps": 30},
        "scenario": {"n_debris": [2, 4], "train": {"seed": 1, "episodes": 2},
                     "validation": {"seed": 2, "episodes": 2},
                     "eval": {"seed": 3, "episodes": 6}},
        "evaluation": e,
        "tracking": {"tracking_uri": f"sqlite:///{root}/mlflow.db"},
    })
    return p.with_root(root)


def test_evaluate_removes_a_stale_run_pointer_and_stale_temp_outputs(tmp_path):
    p = _eval_params(tmp_path)
    build_all(p, tmp_path / "data" / "blueprints", progress=False)
    ptr = tmp_path / "reports" / "mlflow_eval_run.json"
    ptr.parent.mkdir(parents=True)
    ptr.write_text(json.dumps({"run_id": "an-old-run"}))
    stale = [tmp_path / "data" / "telemetry.tmp" / "controller=x", tmp_path / "data" / "eval"
             / "episodes.parquet.tmp", tmp_path / "reports" / "metrics.json.tmp2"]
    for s in stale:
        s.parent.mkdir(parents=True, exist_ok=True)
        s.mkdir() if s.name.startswith("controller") else s.write_text("half")
    evaluate.run(p, log_mlflow=False, progress=False)
    assert not ptr.exists(), "a report would attach to the old run"
    assert not (tmp_path / "data" / "telemetry.tmp").exists()
    assert not any(s.exists() for s in stale[1:])
    assert (tmp_path / "reports" / "metrics.json").exists()
    # with tracking on, the pointer names this evaluation's run
    evaluate.run(p, log_mlflow=True, progress=False)
    assert json.loads(ptr.read_text())["run_id"] != "an-old-run"


def test_evaluate_with_unusable_tracking_changes_nothing(tmp_path):
    p = _eval_params(tmp_path)
    p = make_params({**p.model_dump(mode="json"),
                     "tracking": {"tracking_uri": "sqlite:////nonexistent-folder/m.db"}})
    p = p.with_root(tmp_path)
    build_all(p, tmp_path / "data" / "blueprints", progress=False)
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "metrics.json").write_text("{}\n")
    with pytest.raises(TrackingError):
        evaluate.run(p, log_mlflow=True, progress=False)
    assert (tmp_path / "reports" / "metrics.json").read_text() == "{}\n"


def test_missing_model_fails_the_evaluation_unless_opted_out(tmp_path):
    p = _eval_params(tmp_path, controllers=["ppo", "no_action"])
    assert p.evaluation.require_models
    build_all(p, tmp_path / "data" / "blueprints", progress=False)
    with pytest.raises(FileNotFoundError, match="require_models"):
        evaluate.run(p, log_mlflow=False, progress=False)
    lax = _eval_params(tmp_path, controllers=["ppo", "no_action"], require_models=False)
    m = evaluate.run(lax, log_mlflow=False, progress=False)
    assert set(m) == {"no_action"}


# --------------------------------------------------------------------------- 6. models
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("trust-models")
    old = os.getcwd()
    os.chdir(root)
    try:
        params = tiny_params(root)
        ppo.train(params, out_dir=root / "models" / "ppo", work_dir=root / "w" / "ppo",
                  verbose=False)
        dqn.train(params, out_dir=root / "models" / "dqn", work_dir=root / "w" / "dqn",
                  verbose=False)
    finally:
        os.chdir(old)
    return params, root / "models"


def test_saved_models_carry_their_spec(trained):
    params, models = trained
    for algo in ("ppo", "dqn"):
        for name in ("model.zip", "final.zip", "best.zip"):
            spec, implied = read_spec(models / algo / name)
            assert spec["algo"] == algo and implied == algo
            assert spec["params_hash"] == params.hash()
        assert check_model(models / algo / "model.zip", params, algo)["algo"] == algo
        SB3Policy(params, models / algo / "model.zip", algo=algo)  # loads


def test_wrong_algorithm_zip_is_named(trained, tmp_path):
    params, models = trained
    with pytest.raises(ModelSpecError, match="PPO model, not DQN"):
        SB3Policy(params, models / "ppo" / "model.zip", algo="dqn")
    # a zip without our spec (e.g. saved by plain SB3) is named by its policy class
    import zipfile

    bare = tmp_path / "bare.zip"
    with zipfile.ZipFile(models / "ppo" / "model.zip") as src, \
            zipfile.ZipFile(bare, "w") as dst:
        for item in src.infolist():
            if item.filename != SPEC_FILE:
                dst.writestr(item, src.read(item.filename))
    with pytest.raises(ModelSpecError, match="PPO-type policy, not DQN"):
        check_model(bare, params, "dqn")
    with pytest.raises(ModelSpecError, match="carries no satavoid.json"):
        check_model(bare, params, "ppo")


@pytest.mark.parametrize(("override", "key"), [
    ({"env": {"position_scale_m": 50_000.0}}, "env.position_scale_m"),  # same size, new scale
    ({"env": {"relative_slots": 2}}, "env.relative_slots"),
    ({"training": {"ppo": {"action_deadband": 0.1}}}, "training.ppo.action_deadband"),
    ({"physics": {"thrust_frame": "eci"},
      "training": {"ppo": {"encounter_plane": False}}}, "physics.thrust_frame"),
])
def test_model_with_other_observation_settings_is_refused_naming_the_key(trained, override,
                                                                          key):
    params, models = trained
    base = params.model_dump(mode="json")
    for section, vals in override.items():
        if section == "training":
            base["training"]["ppo"].update(vals["ppo"])
        else:
            base[section].update(vals)
    other = make_params(base)
    with pytest.raises(ModelSpecError, match=key.replace(".", r"\.")):
        SB3Policy(other, models / "ppo" / "model.zip", algo="ppo")


def test_model_spec_ignores_keys_that_do_not_shape_the_policy(trained):
    params, models = trained
    base = params.model_dump(mode="json")
    base["reward"]["eval"]["survival"] = 3.0
    base["evaluation"]["controllers"] = ["ppo"]
    SB3Policy(make_params(base), models / "ppo" / "model.zip", algo="ppo")


# --------------------------------------------------------------------------- 7. files, paths
def test_atomic_files_have_the_usual_mode(tmp_path):
    p = atomic_write_text(tmp_path / "t.md", "x\n")
    assert stat.S_IMODE(p.stat().st_mode) == FILE_MODE
    assert FILE_MODE & 0o044, "group/other cannot read"


def test_report_tables_and_readme_are_world_readable(tmp_path):
    from satavoid.reporting import synthetic
    from satavoid.reporting.report import run as report_run

    params = make_params({"report": {"sample_episodes": 1}})
    synthetic.write_synthetic_inputs(tmp_path, params, controllers=("ppo", "no_action"),
                                     episodes=6, max_steps=30, training_logs=())
    res = report_run(params, root=tmp_path, mlflow_run_file=None, commit="0123abc")
    files = [res.readme, *(f for fs in res.tables.values() for f in fs)]
    assert len(files) > 3
    for f in files:
        assert stat.S_IMODE(Path(f).stat().st_mode) == FILE_MODE, f


def test_replace_path_swaps_folders_and_remove_stale(tmp_path):
    final = tmp_path / "telemetry"
    final.mkdir()
    (final / "old").write_text("old")
    tmp = tmp_path / "telemetry.tmp"
    tmp.mkdir()
    (tmp / "new").write_text("new")
    replace_path(tmp, final)
    assert [p.name for p in final.iterdir()] == ["new"]
    assert not tmp.exists() and not list(tmp_path.glob(".telemetry.old-*"))
    (tmp_path / "telemetry.tmp").mkdir()
    (tmp_path / ".metrics.json.abc.tmp").write_text("")
    removed = remove_stale(final, tmp_path / "metrics.json")
    assert {p.name for p in removed} == {"telemetry.tmp", ".metrics.json.abc.tmp"}


def test_stage_scripts_resolve_paths_from_the_params_folder(tmp_path):
    """Run from another folder, a stage reads and writes the project's data, not the cwd's."""
    proj = tmp_path / "proj"
    proj.mkdir()
    base = yaml.safe_load((REPO_ROOT / "params.yaml").read_text())
    base["scenario"].update({"train": {"seed": 1, "episodes": 2},
                             "validation": {"seed": 2, "episodes": 2},
                             "eval": {"seed": 3, "episodes": 2}, "n_debris": [2, 3]})
    (proj / "params.yaml").write_text(yaml.safe_dump(base))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    subprocess.run([PY, str(REPO_ROOT / "pipeline" / "build_blueprints.py"), "--params",
                    str(proj / "params.yaml")], cwd=elsewhere, check=True, timeout=300,
                   capture_output=True)
    assert (proj / "data" / "blueprints" / "manifest.json").exists()
    assert not any(elsewhere.iterdir())


def test_code_run_outside_the_repo_root_uses_it():
    params = load_params(REPO_ROOT / "params.yaml")
    assert params.root == REPO_ROOT
    assert params.path("data/blueprints") == REPO_ROOT / "data" / "blueprints"
    assert params.path("/abs/x") == Path("/abs/x")


def test_metrics_json_holds_no_nan_or_infinity(tmp_path):
    """An episode with no object (min distance inf) or no bound (NaN) is null, not
    -Infinity/NaN (which are not JSON and broke readers)."""
    import pandas as pd

    from satavoid.env.reward import COMPONENTS
    from satavoid.evaluation.metrics import metrics_from_episodes, write_metrics

    row = {"controller": "no_action", "episode": 0, "blueprint_id": "eval-00000", "seed": 3,
           "outcome": "success", "success": True, "steps": 10, "reward": 1.0,
           "delta_v_mps": 0.0, "min_distance_m": float("inf"), "fuel_used_kg": 0.0,
           "collision_step": -1, "dv_bound_mps": float("nan"), "pc_initial": float("nan"),
           "pc_final": 0.0, **{f"r_{c}": 0.0 for c in COMPONENTS}}
    m = metrics_from_episodes(pd.DataFrame([row]))
    write_metrics(m, tmp_path / "metrics.json")
    text = (tmp_path / "metrics.json").read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert m["no_action"]["avg_min_distance_m"] is None
    assert m["no_action"]["mission_success_rate"] == 1.0
