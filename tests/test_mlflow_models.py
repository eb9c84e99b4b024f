"""MLflow as its users use it (satavoid.mlflow_models, satavoid.tracking.set_experiment): the
policies as pyfunc models that reproduce SB3Policy bit for bit, registry versions carrying
their evaluation metrics, the blueprint splits as dataset inputs, where artifacts go, and a
real `mlflow server` store that is moved to another folder and still serves its models."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.exceptions import MlflowException

from satavoid import mlflow_models as mm
from satavoid.config import parse_params
from satavoid.controllers.learned import SB3Policy, dqn_action_table
from satavoid.controllers.model_spec import ModelSpecError, save_model
from satavoid.env.core import BatchedCore
from satavoid.env.observation import obs_dim, observe
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.scenario.blueprint import BlueprintError
from satavoid.scenario.generator import ScenarioGenerator
from satavoid.tracking import ARTIFACTS_DIR, start_run
from satavoid.training import dqn, ppo


def tiny_params(uri: str, **training):
    tr = {
        "curriculum": [],
        "eval_every_steps": 128,
        "validation_episodes": 2,
        "checkpoint_every_steps": 100_000,
        "ppo": {"total_timesteps": 128, "n_envs": 2, "n_steps": 64, "batch_size": 64,
                "n_epochs": 1, "net_arch": [16]},
        "dqn": {"total_timesteps": 128, "n_envs": 2, "buffer_size": 500, "learning_starts": 64,
                "batch_size": 32, "target_update_interval": 100, "log_every_steps": 64,
                "net_arch": [16]},
    }
    for k, v in training.items():
        tr[k] = {**tr[k], **v} if isinstance(v, dict) else v
    return parse_params({
        "env": {"max_steps": 30, "obs_debris": 4, "relative_slots": None},
        "scenario": {"max_debris": 4, "n_debris": [2, 4], "train": {"episodes": 4, "seed": 1001},
                     "validation": {"episodes": 4, "seed": 2002},
                     "eval": {"episodes": 4, "seed": 3003}},
        "training": tr,
        "tracking": {"tracking_uri": uri, "experiment_name": "mlflow-models-test"},
    })


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A local sqlite store in its own folder; the working directory is elsewhere."""
    d = tmp_path_factory.mktemp("store")
    cwd = tmp_path_factory.mktemp("cwd")
    old = os.getcwd()
    os.chdir(cwd)
    yield d, cwd
    os.chdir(old)
    mlflow.set_tracking_uri(None)


@pytest.fixture(scope="module")
def params(store):
    return tiny_params(f"sqlite:///{store[0] / 'mlflow.db'}")


@pytest.fixture(autouse=True)
def _local_store(params):
    """Every test starts on the module's local store (a test may switch to a server)."""
    mlflow.set_tracking_uri(params.tracking.tracking_uri)
    yield
    if mlflow.active_run() is not None:
        mlflow.end_run("FAILED")


def build_model(params, algo: str, path: Path, seed: int = 7) -> Path:
    """An SB3 model as training builds it (make_model on the wrapped SatAvoidVecEnv), its
    action layer scaled so the outputs spread over the throttle range (some inside the PPO
    deadband, some outside), saved as training saves it (zip + spec)."""
    mod = ppo if algo == "ppo" else dqn
    env = mod.spec(params).wrap_env(SatAvoidVecEnv(params, 2, split="train", seed=1))
    model = mod.make_model(params, env)
    torch.manual_seed(seed)
    with torch.no_grad():
        layer = model.policy.action_net if algo == "ppo" else model.policy.q_net.q_net[-1]
        layer.weight.normal_(0.0, 0.1)
    return save_model(model, path, params, algo)


@pytest.fixture(scope="module")
def zips(params, store):
    return {a: build_model(params, a, store[0] / f"{a}.zip") for a in ("ppo", "dqn")}


def real_core(params, policy, steps: int = 3) -> BatchedCore:
    """A BatchedCore on 4 validation blueprints, stepped `steps` times by `policy`."""
    bps = ScenarioGenerator(params).build_split("validation", 4)
    core = BatchedCore(params, len(bps), "eval")
    core.load(np.arange(len(bps)), bps)
    for _ in range(steps):
        core.step(policy.act(core))
    return core


@pytest.fixture(scope="module")
def logged(params, zips):
    """Both policies logged into one training-like run of the local store."""
    out = {}
    with start_run(params, stage="train_test") as run:
        for algo, z in zips.items():
            out[algo] = mm.log_policy_model(z, params, algo)
    return run.info.run_id, out


# --------------------------------------------------------------------------- pyfunc
@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_pyfunc_reproduces_sb3policy_bit_for_bit(params, zips, logged, algo):
    info = logged[1][algo]
    pol = SB3Policy(params, zips[algo], algo)
    core = real_core(params, pol)
    ref = pol.act(core)
    model = mlflow.pyfunc.load_model(info.model_uri)
    obs = observe(core)
    got = model.predict(obs)
    assert got.dtype == ref.dtype and got.shape == (4, 3)
    assert np.array_equal(got, ref)
    frame = pd.DataFrame(obs, columns=[f"o{i}" for i in range(obs.shape[1])])
    assert np.array_equal(model.predict(frame), ref)
    raw, _ = pol.model.predict(obs, deterministic=True)
    if algo == "ppo":  # the Gaussian mean, before the model's own deadband
        mode = pol.model.policy.get_distribution(pol.model.policy.obs_to_tensor(obs)[0]).mode()
        raw = np.clip(mode.detach().numpy(), -1, 1)
        # the whole head (deadband, gate, encounter plane, authority) is part of the model
        from satavoid.env.action import PPO_HEAD_KWARGS, action_head_of

        head = [getattr(params.training.ppo, k) for k in PPO_HEAD_KWARGS]
        # (the batched mode differs from the model's one-at-a-time predict in the last bits)
        np.testing.assert_allclose(got, action_head_of(raw, obs, *head), rtol=1e-5, atol=1e-6)
        assert not np.allclose(got, raw)
    else:  # the DQN index went through the action table
        table = dqn_action_table(params.training.dqn.a0)
        assert np.array_equal(got, table[raw])


def test_pyfunc_has_signature_example_and_tags(params, zips, logged):
    run_id, infos = logged
    info = infos["ppo"]
    n = obs_dim(params)
    inp = info.signature.inputs.inputs[0]
    out = info.signature.outputs.inputs[0]
    assert (inp.type, inp.shape) == (np.dtype(np.float32), (-1, n))
    assert (out.type, out.shape) == (np.dtype(np.float64), (-1, 3))
    example = mlflow.models.Model.load(info.model_uri).load_input_example(
        mlflow.artifacts.download_artifacts(info.model_uri))
    assert np.array_equal(np.asarray(example, dtype=np.float32), mm.example_observations(params))
    lm = mlflow.get_logged_model(info.model_id)
    assert lm.name == "policy" and lm.tags[mm.SHA_TAG] == mm.sha256_file(zips["ppo"])
    tags = mlflow.get_run(run_id).data.tags
    assert tags[mm.RUN_URI_TAG] in (infos["ppo"].model_uri, infos["dqn"].model_uri)


def test_pyfunc_refuses_wrong_observations(params, logged):
    model = mlflow.pyfunc.load_model(logged[1]["ppo"].model_uri)
    n = obs_dim(params)
    with pytest.raises(MlflowException, match="shape"):
        model.predict(np.zeros((2, n + 1), np.float32))
    with pytest.raises(MlflowException, match="float32"):
        model.predict(np.zeros((2, n), np.float64))
    bad = np.zeros((3, n), np.float32)
    bad[1, 5] = np.nan
    with pytest.raises(mm.PolicyModelError, match=r"rows \[1\]"):
        model.unwrap_python_model().predict(None, bad)


def test_pyfunc_refuses_a_changed_zip(params, logged, tmp_path):
    local = Path(mlflow.artifacts.download_artifacts(logged[1]["dqn"].model_uri,
                                                     dst_path=str(tmp_path)))
    z = next(local.rglob("dqn.zip"))
    z.write_bytes(z.read_bytes() + b"\0")
    with pytest.raises(mm.PolicyModelError, match="sha256"):
        mlflow.pyfunc.load_model(str(local))


def test_log_policy_model_refuses_a_zip_of_other_params(params, zips):
    other = tiny_params(params.tracking.tracking_uri, ppo={"action_deadband": 0.2})
    with start_run(params, stage="train_test"), \
            pytest.raises(ModelSpecError, match="training.ppo.action_deadband"):
        mm.log_policy_model(zips["ppo"], other, "ppo")
    with pytest.raises(mm.PolicyModelError, match="active MLflow run"):
        mm.log_policy_model(zips["ppo"], params, "ppo")


def test_log_policy_model_registers_when_named(params, zips):
    with start_run(params, stage="train_test"):
        info = mm.log_policy_model(zips["dqn"], params, "dqn", registered_name="test-direct")
    assert mlflow.MlflowClient().get_model_version("test-direct", "1").source == info.model_uri


# --------------------------------------------------------------------------- registry
METRICS = {"ppo": {"success_rate": 0.75, "success_rate_ci95": [0.5, 0.9], "collisions": 1,
                   "terminations": {"collision": 1, "timeout": 3}, "dv_efficiency": None},
           "dqn": {"success_rate": 0.5, "collisions": 2}}


def test_register_evaluated_tags_the_version_with_its_metrics(params, logged):
    run_id, infos = logged
    with start_run(params, stage="evaluate") as ev:
        mv = mm.register_evaluated(run_id, "test-by-run", METRICS["dqn"])
        mv2 = mm.register_evaluated(infos["ppo"].model_uri, "test-by-uri", METRICS["ppo"])
    tags = mlflow.MlflowClient().get_model_version("test-by-uri", mv2.version).tags
    assert tags["eval.success_rate"] == "0.75"
    assert json.loads(tags["eval.success_rate_ci95"]) == [0.5, 0.9]
    assert tags["eval.terminations.collision"] == "1" and tags["eval.dv_efficiency"] == "null"
    assert tags["eval_run_id"] == ev.info.run_id
    assert mv2.source == infos["ppo"].model_uri
    # by run id: the policy that run logged last (its policy_model_uri tag)
    assert mv.source == mlflow.get_run(run_id).data.tags[mm.RUN_URI_TAG]
    assert mm.metric_tags({"x": 0.1 + 0.2})["eval.x"] == repr(0.1 + 0.2)


def test_register_evaluated_policies_finds_the_logged_bytes(params, zips, logged, store):
    infos = logged[1]
    ctrls = [SB3Policy(params, zips["ppo"], "ppo"), SB3Policy(params, zips["dqn"], "dqn")]
    with start_run(params, stage="evaluate") as ev:
        versions = mm.register_evaluated_policies(params, ctrls, METRICS)
    assert [v.name for v in versions] == ["satavoid-ppo", "satavoid-dqn"]
    for v, algo in zip(versions, ("ppo", "dqn")):  # a policy logged from these exact bytes
        lm = mlflow.get_logged_model(v.source.removeprefix("models:/"))
        assert lm.tags[mm.SHA_TAG] == mm.sha256_file(zips[algo])
        assert lm.source_run_id != ev.info.run_id
    assert versions[0].source == infos["ppo"].model_uri
    assert mm.RUN_URI_TAG not in mlflow.get_run(ev.info.run_id).data.tags  # nothing re-logged
    # a zip never logged (other bytes): logged into the evaluation run, then registered
    fresh = build_model(params, "ppo", store[0] / "fresh" / "ppo.zip", seed=8)
    pol = SB3Policy(params, fresh, "ppo")
    with start_run(params, stage="evaluate") as ev2:
        (v,) = mm.register_evaluated_policies(params, [pol], {"ppo": METRICS["ppo"]})
    assert v.source == mlflow.get_run(ev2.info.run_id).data.tags[mm.RUN_URI_TAG]
    assert v.source not in (infos["ppo"].model_uri, infos["dqn"].model_uri)
    client = mlflow.MlflowClient()
    n_ppo = len(client.search_model_versions("name = 'satavoid-ppo'"))
    with start_run(params, stage="evaluate"), pytest.raises(mm.PolicyModelError, match="dqn"):
        mm.register_evaluated_policies(params, ctrls, {"ppo": METRICS["ppo"]})
    assert len(client.search_model_versions("name = 'satavoid-ppo'")) == n_ppo  # none at all


# --------------------------------------------------------------------------- datasets
def test_log_blueprint_datasets(params, store):
    from satavoid.scenario.store import build_all

    bp_dir = store[0] / "blueprints"
    manifest = build_all(params, out_dir=bp_dir, progress=False)
    with start_run(params, stage="train_test") as run:
        mm.log_blueprint_datasets(params, bp_dir, episodes_used={"eval": 3, "train": None})
    inputs = mlflow.get_run(run.info.run_id).inputs.dataset_inputs
    by_ctx = {{t.key: t.value for t in i.tags}["mlflow.data.context"]: i for i in inputs}
    assert sorted(by_ctx) == ["eval", "train", "validation"]
    for split, e in manifest["splits"].items():
        i = by_ctx[split]
        tags = {t.key: t.value for t in i.tags}
        assert i.dataset.name == f"blueprints-{split}"
        assert i.dataset.digest == e["sha256"][:32] and tags["sha256"] == e["sha256"]
        assert json.loads(i.dataset.source)["uri"] == str((bp_dir / e["file"]).resolve())
        assert tags["episodes"] == str(e["episodes"]) and tags["seed"] == str(e["seed"])
        assert tags.get("episodes_used") == ("3" if split == "eval" else None)
        cols = {c["name"]: c for c in json.loads(i.dataset.schema)["mlflow_colspec"]}
        assert cols["index"]["type"] == "long" and cols["agent_r_m"]["type"] == "array"
    other = params.model_copy(update={"seed": params.seed + 1})
    with start_run(params, stage="train_test"), \
            pytest.raises(BlueprintError, match="built with other params"):
        mm.log_blueprint_datasets(other, bp_dir)
    (bp_dir / "eval.parquet").write_bytes((bp_dir / "eval.parquet").read_bytes() + b"\0")
    with start_run(params, stage="train_test"), \
            pytest.raises(BlueprintError, match="eval.parquet: sha256"):
        mm.log_blueprint_datasets(params, bp_dir, splits=["eval"])
    # a stage that only regenerates the episodes: skipped, with the reason as a run tag
    with start_run(params, stage="train_test") as run:
        got = mm.log_blueprint_datasets(params, bp_dir, splits=["validation", "eval"],
                                        required=False)
        assert mm.log_blueprint_datasets(params, store[0] / "none", required=False) == []
    assert [ds.name for ds in got] == ["blueprints-validation"]
    r = mlflow.get_run(run.info.run_id)
    assert [i.dataset.name for i in r.inputs.dataset_inputs] == ["blueprints-validation"]
    skipped = r.data.tags[mm.SKIPPED_TAG].split("\n")
    assert len(skipped) == 2
    assert "eval.parquet: sha256" in skipped[0] and "manifest.json not found" in skipped[1]


# --------------------------------------------------------------------------- artifact location
def test_local_store_keeps_artifacts_beside_the_db(store, tmp_path):
    """Not in ./mlruns of whatever folder the first run started in (a `dvc exp run --temp`
    copy, deleted afterwards), but in <db folder>/mlartifacts."""
    db_dir = tmp_path / "s"
    db_dir.mkdir()
    p = tiny_params(f"sqlite:///{db_dir / 'mlflow.db'}")
    with start_run(p, stage="test") as run:
        mlflow.log_text("hello", "note.txt")
    uri = run.info.artifact_uri
    assert Path(uri.removeprefix("file://")).is_relative_to(db_dir / ARTIFACTS_DIR)
    assert (Path(uri.removeprefix("file://")) / "note.txt").read_text() == "hello"
    assert not (Path.cwd() / "mlruns").exists()


def test_local_store_records_absolute_locations(tmp_path):
    """Why a served store is the portable recipe: without a server MLflow resolves even a
    relative artifact location against the working directory and stores it absolute, so a
    moved sqlite store no longer finds its artifacts."""
    a = tmp_path / "a"
    a.mkdir()
    old = os.getcwd()
    os.chdir(a)
    try:
        client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{a / 'mlflow.db'}")
        exp = client.create_experiment("rel", artifact_location="./mlartifacts")
        assert client.get_experiment(exp).artifact_location == str(a / "mlartifacts")
        run = client.create_run(exp)
        client.log_text(run.info.run_id, "hello", "note.txt")
    finally:
        os.chdir(old)
    shutil.move(a, tmp_path / "b")
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'b' / 'mlflow.db'}")
    with pytest.raises(Exception):  # noqa: B017 (whatever MLflow raises for a missing path)
        client.download_artifacts(run.info.run_id, "note.txt", str(tmp_path))


# --------------------------------------------------------------------------- a real server
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def mlflow_server(store_dir: Path, timeout_s: float = 120.0):
    """`mlflow server` as the README recipe runs it, from the store folder with relative
    paths; stopped (its process group) at the end, also on failure."""
    port = free_port()
    log_path = store_dir.parent / f"server-{port}.log"
    cmd = [str(Path(sys.executable).with_name("mlflow")), "server",
           "--backend-store-uri", "sqlite:///mlflow.db", "--artifacts-destination",
           "./mlartifacts", "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    with open(log_path, "wb") as log:
        env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}  # no job runner
        proc = subprocess.Popen(cmd, cwd=store_dir, stdout=log, stderr=subprocess.STDOUT,
                                env=env, start_new_session=True)
    try:
        import requests

        url = f"http://127.0.0.1:{port}"
        t_end = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                pytest.fail(f"mlflow server exited ({proc.returncode}):\n"
                            + log_path.read_text()[-3000:])
            try:
                if requests.get(url + "/health", timeout=2).status_code == 200:
                    break
            except requests.RequestException:
                pass
            if time.monotonic() > t_end:
                pytest.fail(f"mlflow server: no /health within {timeout_s} s:\n"
                            + log_path.read_text()[-3000:])
            time.sleep(0.3)
        yield url
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


@pytest.mark.slow
def test_served_store_moves_and_serves_the_registered_policy(tmp_path):
    """Train PPO through the project's path into a real server, log and register the policy
    as the training and evaluation hooks do, move the store folder (db + artifacts), serve it
    from the new folder: the run's artifacts download and models:/satavoid-ppo/1 reproduces
    SB3Policy bit for bit."""
    a = tmp_path / "store-a"
    a.mkdir()
    with mlflow_server(a) as url:
        params = tiny_params(url, ppo={"action_deadband": 0.0})
        res = ppo.train(params, out_dir=tmp_path / "models" / "ppo", work_dir=tmp_path / "w",
                        verbose=False)
        zip_path = res.out_dir / "model.zip"
        with mlflow.start_run(run_id=res.run_id):  # common.py's hook, in the training run
            info = mm.log_policy_model(zip_path, params, "ppo")
        with start_run(params, stage="evaluate"):  # evaluate.py's hook
            (mv,) = mm.register_evaluated_policies(
                params, [SB3Policy(params, zip_path, "ppo")], {"ppo": {"success_rate": 0.5}})
        assert mv.name == "satavoid-ppo" and mv.version == "1" and mv.source == info.model_uri
        exp = mlflow.get_experiment_by_name(params.tracking.experiment_name)
        assert exp.artifact_location.startswith("mlflow-artifacts:/")
    b = tmp_path / "elsewhere" / "store-b"
    b.parent.mkdir()
    shutil.move(a, b)
    assert not a.exists()
    with mlflow_server(b) as url:
        mlflow.set_tracking_uri(url)
        got_sel = mlflow.artifacts.download_artifacts(run_id=res.run_id,
                                                      artifact_path="selected.json",
                                                      dst_path=str(tmp_path / "dl"))
        assert json.loads(Path(got_sel).read_text()) == json.loads(
            (res.out_dir / "selected.json").read_text())
        model = mlflow.pyfunc.load_model("models:/satavoid-ppo/1")
        pol = SB3Policy(params, zip_path, "ppo")
        core = real_core(params, pol)
        ref = pol.act(core)
        assert np.abs(ref).max() > 0
        assert np.array_equal(model.predict(observe(core)), ref)
        tags = mlflow.MlflowClient().get_model_version("satavoid-ppo", "1").tags
        assert tags["eval.success_rate"] == "0.5"
