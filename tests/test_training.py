"""Training stages (src/satavoid/training/): determinism, curriculum, resume, DQN wrapper,
MLflow tracking and the models/<algo>/ contract, on tiny budgets (CPU, well under 2 min)."""

from __future__ import annotations

import csv
import json
import math
import os

import mlflow
import numpy as np
import pytest
import torch
from stable_baselines3.common.callbacks import BaseCallback

from satavoid.config import parse_params
from satavoid.controllers.learned import dqn_action_table
from satavoid.controllers.model_spec import save_model
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.training import common, dqn, ppo

STAGES = [
    {"name": "a", "steps": 300, "collision_probability": 0.3, "debris_radius_m": 25.0},
    {"name": "b", "steps": 400, "collision_probability": 0.6, "debris_radius_m": 50.0},
    {"name": "c", "steps": 200, "collision_probability": 1.0, "debris_radius_m": 100.0},
]  # sums to 900 < 1024: the last stage runs on to the end


def tiny_params(workspace, **training):
    tr = {
        "use_checkpoint": "best",
        "curriculum": STAGES,
        "eval_every_steps": 256,
        "validation_episodes": 4,
        "checkpoint_every_steps": 256,
        "ppo": {"total_timesteps": 1024, "n_envs": 2, "n_steps": 64, "batch_size": 32,
                "n_epochs": 2, "net_arch": [32, 32]},
        "dqn": {"total_timesteps": 1024, "n_envs": 2, "buffer_size": 2000,
                "learning_starts": 200, "batch_size": 32, "target_update_interval": 100,
                "log_every_steps": 200, "net_arch": [32, 32]},
    }
    tr.update(training)
    return parse_params({
        "env": {"max_steps": 30, "obs_debris": 4, "relative_slots": None},
        "scenario": {"max_debris": 4, "n_debris": [2, 4]},
        "training": tr,
        "tracking": {"tracking_uri": f"sqlite:///{workspace}/mlflow.db"},
    })


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    d = tmp_path_factory.mktemp("training")
    old = os.getcwd()
    os.chdir(d)  # MLflow's default artifact root is relative to the working directory
    yield d
    os.chdir(old)


@pytest.fixture(scope="module")
def params(workspace):
    return tiny_params(workspace)


def run(mod, params, workspace, tag, **kw):
    return mod.train(params, out_dir=workspace / tag / "out", work_dir=workspace / tag / "work",
                     verbose=False, **kw)


@pytest.fixture(scope="module")
def ppo_ref(params, workspace):
    return run(ppo, params, workspace, "ppo_ref")


@pytest.fixture(scope="module")
def dqn_ref(params, workspace):
    return run(dqn, params, workspace, "dqn_ref")


def weights(model) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def assert_same_weights(a, b) -> None:
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


def same_rows(a: list[dict], b: list[dict]) -> bool:
    def norm(rows):
        return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                 for k, v in r.items()} for r in rows]
    return norm(a) == norm(b)


class Interrupt(BaseCallback):
    def __init__(self, at: int):
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            raise KeyboardInterrupt
        return True


# --------------------------------------------------------------------------- determinism
def test_ppo_same_params_same_weights(ppo_ref, params, workspace):
    again = run(ppo, params, workspace, "ppo_again")
    assert_same_weights(ppo_ref.model, again.model)
    assert same_rows(ppo_ref.progress, again.progress)
    assert same_rows(ppo_ref.validation, again.validation)
    assert ppo_ref.timesteps == 1024
    assert [r["timesteps"] for r in ppo_ref.validation] == [256, 512, 768, 1024]


def test_ppo_model_files_hold_the_trained_weights(ppo_ref):
    out = ppo_ref.out_dir
    final = ppo.load_model(out / "final.zip")
    assert_same_weights(final, ppo_ref.model)
    sel = json.loads((out / "selected.json").read_text())
    assert sel["checkpoint"] == "best"
    best = max(ppo_ref.validation, key=lambda r: (r["success_rate"], -r["avg_delta_v_mps"]))
    assert sel["timesteps"] == best["timesteps"] == sel["best"]["timesteps"]
    assert sel["final"]["timesteps"] == 1024
    assert_same_weights(ppo.load_model(out / "model.zip"), ppo.load_model(out / "best.zip"))


def test_outputs_follow_the_contract(ppo_ref):
    out = ppo_ref.out_dir
    with open(out / "progress.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(common.PROGRESS_COLUMNS)
    assert len(rows) == 1024 // 128  # one row per rollout (n_steps 64 x 2 envs)
    with open(out / "validation.csv") as fh:
        vrows = list(csv.DictReader(fh))
    assert list(vrows[0]) == list(common.VALIDATION_COLUMNS)
    assert [int(r["timesteps"]) for r in vrows] == [256, 512, 768, 1024]
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in vrows)
    assert not list(out.glob(".*tmp*"))
    assert not (out.parent / "work").exists()  # a completed run clears its checkpoints


# --------------------------------------------------------------------------- curriculum
def test_curriculum_switches_at_step_counts(ppo_ref):
    assert ppo_ref.curriculum_switches == [
        {"timesteps": 0, "index": 0, "name": "a"},
        {"timesteps": 300, "index": 1, "name": "b"},
        {"timesteps": 700, "index": 2, "name": "c"},
    ]
    stage = ppo_ref.env.stage
    assert (stage.name, stage.collision_probability, stage.debris_radius_m) == ("c", 1.0, 100.0)
    # every progress row carries the stage in force at its step count
    cur = common.Curriculum(parse_params({"training": {"curriculum": STAGES}}).training.curriculum)
    assert [r["stage"] for r in ppo_ref.progress] == [
        cur.phase_at(r["timesteps"]).name for r in ppo_ref.progress]
    # the episodes drawn carry their stage: the env's current ones are from the last stage
    assert {bp.stage for bp in ppo_ref.env.core.blueprints} <= {"b", "c"}


def test_curriculum_schedule_edges():
    stages = parse_params({"training": {"curriculum": STAGES}}).training.curriculum
    cur = common.Curriculum(stages)
    assert [cur.index_at(t) for t in (0, 299, 300, 699, 700, 899, 900, 10**7)] == [
        0, 0, 1, 1, 2, 2, 2, 2]
    assert cur.phases[-1].end is None
    none = common.Curriculum(())
    assert none.index_at(12345) == 0 and none.phases[0].stage is None


# --------------------------------------------------------------------------- resume
def test_ppo_resume_after_interrupt_reproduces_the_run(ppo_ref, params, workspace):
    out = workspace / "ppo_resume" / "out"
    work = workspace / "ppo_resume" / "work"
    with pytest.raises(KeyboardInterrupt):
        run(ppo, params, workspace, "ppo_resume", callbacks=[Interrupt(600)])
    assert not (out / "model.zip").exists()  # never a partial (or stale) model
    assert not (out / "selected.json").exists()
    latest = json.loads((work / "latest.json").read_text())
    assert latest["timesteps"] == 512 and latest["params_hash"] == params.hash()
    assert common.find_checkpoint(work, params, "ppo") is not None
    other = tiny_params(workspace, eval_every_steps=512)
    assert common.find_checkpoint(work, other, "ppo") is None  # other params: fresh start

    resumed = run(ppo, params, workspace, "ppo_resume")
    assert resumed.resumed_from == 512
    assert (out / "model.zip").exists() and (out / "final.zip").exists()
    assert not work.exists()
    assert_same_weights(resumed.model, ppo_ref.model)
    assert same_rows(resumed.progress, ppo_ref.progress)
    assert same_rows(resumed.validation, ppo_ref.validation)
    assert resumed.curriculum_switches == ppo_ref.curriculum_switches
    # the resumed MLflow run holds the whole series (earlier part re-logged)
    hist = mlflow.MlflowClient().get_metric_history(resumed.run_id, "val/success_rate")
    assert sorted(m.step for m in hist) == [256, 512, 768, 1024]


# --------------------------------------------------------------------------- DQN
def test_dqn_wrapper_maps_actions_through_the_table(params):
    base = SatAvoidVecEnv(params, 2, seed=5)
    env = dqn.DiscreteActionVecEnv(base, a0=0.5)
    assert env.action_space.n == 7
    table = dqn_action_table(0.5)
    np.testing.assert_array_equal(env.table, table)
    env.reset()
    for a in ([0, 1], [2, 3], [4, 5], [6, 0]):
        env.step_async(np.array(a))
        np.testing.assert_array_equal(base._actions, table[a])
        obs, rew, done, infos = env.step_wait()
        assert obs.shape == (2,) + base.observation_space.shape and len(infos) == 2
    assert {tuple(r) for r in table} == {
        (0, 0, 0), (0.5, 0, 0), (-0.5, 0, 0), (0, 0.5, 0), (0, -0.5, 0), (0, 0, 0.5),
        (0, 0, -0.5)}


def test_dqn_trains_deterministically_and_resumes(dqn_ref, params, workspace):
    assert dqn_ref.curriculum_switches[-1] == {"timesteps": 700, "index": 2, "name": "c"}
    assert [r["timesteps"] for r in dqn_ref.progress] == [200, 400, 600, 800, 1000, 1024]
    with pytest.raises(KeyboardInterrupt):
        run(dqn, params, workspace, "dqn_resume", callbacks=[Interrupt(700)])
    work = workspace / "dqn_resume" / "work"
    assert (work / json.loads((work / "latest.json").read_text())["dir"]
            / "replay_observations.npy").exists()
    resumed = run(dqn, params, workspace, "dqn_resume")
    assert resumed.resumed_from == 512
    assert_same_weights(resumed.model, dqn_ref.model)  # q_net and q_net_target
    assert same_rows(resumed.progress, dqn_ref.progress)
    assert same_rows(resumed.validation, dqn_ref.validation)


# --------------------------------------------------------------------------- MLflow
def test_mlflow_run_has_tags_metrics_and_artifacts(ppo_ref, params):
    client = mlflow.MlflowClient(tracking_uri=params.tracking.tracking_uri)
    r = client.get_run(ppo_ref.run_id)
    tags = r.data.tags
    assert tags["stage"] == "train_ppo"
    assert tags["params_hash"] == params.hash()
    assert tags["git_commit"] and tags["dvc_experiment"]
    assert tags["selected_checkpoint"] == "best"
    assert r.data.params["training.ppo.n_steps"] == "64"
    for key in ("train/ep_rew_mean", "train/collision_rate", "train/dv_mean_mps",
                "curriculum/stage_index", "val/success_rate", "val/avg_delta_v_mps",
                "val/avg_reward", "train/value_loss", "train/policy_gradient_loss",
                "train/approx_kl", "selected/success_rate"):
        assert key in r.data.metrics, key
    steps = [m.step for m in client.get_metric_history(ppo_ref.run_id, "train/ep_rew_mean")]
    assert steps == [row["timesteps"] for row in ppo_ref.progress
                     if not math.isnan(row["ep_rew_mean"])]
    stage_idx = client.get_metric_history(ppo_ref.run_id, "curriculum/stage_index")
    assert {(m.step, m.value) for m in stage_idx} >= {(0, 0.0), (300, 1.0), (700, 2.0)}
    arts = {a.path for a in client.list_artifacts(ppo_ref.run_id)}
    assert {"model", "config", "selected.json", "progress.csv", "validation.csv"} <= arts
    assert {a.path for a in client.list_artifacts(ppo_ref.run_id, "model")} == {
        "model/model.zip"}
    assert {a.path for a in client.list_artifacts(ppo_ref.run_id, "config")} == {
        "config/params.json", "config/params.yaml"}


def test_clearing_the_work_dir_spares_foreign_files(tmp_path):
    work = tmp_path / "work"
    (work / "ckpt-000000000512").mkdir(parents=True)
    (work / "ckpt-000000000512" / "state.pkl").write_bytes(b"x")
    (work / "latest.json").write_text("{}")
    (work / "best.zip").write_bytes(b"x")
    (work / "notes.txt").write_text("mine")
    common._clear_work_dir(work)
    assert sorted(p.name for p in work.iterdir()) == ["notes.txt"]
    (work / "notes.txt").unlink()
    common._clear_work_dir(work)
    assert not work.exists()


# --------------------------------------------------------------------------- PPO action head
def test_deadband_values():
    from satavoid.env.action import deadband

    a = np.array([[-1.0, -0.6, -0.2], [0.0, 0.19, 0.2], [0.25, 0.6, 1.0]])
    out = deadband(a, 0.2)
    np.testing.assert_allclose(out, [[-1.0, -0.5, 0.0], [0.0, 0.0, 0.0],
                                     [0.0625, 0.5, 1.0]], atol=1e-15)
    np.testing.assert_array_equal(deadband(a, 0.0), a)  # width 0: the paper's head
    np.testing.assert_array_equal(deadband([[3.0, -2.0, 0.5]], 0.0), [[1.0, -1.0, 0.5]])
    x = np.linspace(-1, 1, 2001)[:, None].repeat(3, axis=1)
    y = deadband(x, 0.1)
    assert np.all(np.diff(y[:, 0]) >= 0) and np.max(np.abs(np.diff(y[:, 0]))) < 2e-3
    with pytest.raises(ValueError, match="deadband width"):
        deadband(a, 1.0)
    with pytest.raises(Exception, match="action_deadband"):
        parse_params({"training": {"ppo": {"action_deadband": 1.0}}})


def test_ppo_trains_validates_and_evaluates_through_the_same_head(tmp_path, monkeypatch):
    """The throttle the env receives in training is the head (deadband, conjunction gate,
    encounter plane, throttle authority) of the raw sample; the saved policy (DeadbandPolicy)
    applies that same head to its deterministic output, and validation and SB3Policy
    (evaluation) fly exactly what the model predicts."""
    from satavoid.controllers.learned import SB3Policy, sample_head
    from satavoid.controllers.policies import DeadbandPolicy
    from satavoid.env.action import action_head_of, authority, deadband, encounter_plane
    from satavoid.env.core import BatchedCore
    from satavoid.env.observation import observe, threat_gate
    from satavoid.env.vec_env import ActionHeadVecEnv

    params = tiny_params(tmp_path, curriculum=STAGES[:1],
                         ppo={"total_timesteps": 256, "n_envs": 2, "n_steps": 64,
                              "batch_size": 32, "n_epochs": 1, "net_arch": [16],
                              "action_deadband": 0.4, "threat_gate": 2.0,
                              "action_scale": 0.2})
    head = sample_head(params, "ppo")
    base = SatAvoidVecEnv(params, 2, seed=3)
    env = ActionHeadVecEnv(base, head)
    obs0 = env.reset()
    raw = np.array([[0.3, -0.5, 1.0], [-0.4, 0.7, 0.0]])
    env.step_async(raw)
    np.testing.assert_allclose(base._actions, action_head_of(raw, obs0, 0.4, 2.0, 0.2, 45.0, True))
    assert threat_gate(obs0, 2.0).all()  # both gates open: deadband, plane, authority
    np.testing.assert_allclose(base._actions, encounter_plane(deadband(raw, 0.4), obs0)
                               * authority(obs0, 0.2, 45.0))
    env.step_wait()

    model = ppo.make_model(params, env)
    assert isinstance(model.policy, DeadbandPolicy) and model.policy.action_deadband == 0.4
    path = save_model(model, tmp_path / "m.zip", params, "ppo")
    core = BatchedCore(params, 3, "eval")
    core.load(np.arange(3), common.validation_blueprints(params, 3))
    obs = observe(core)
    mean = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0]).mode()
    mean = np.clip(mean.detach().numpy(), -1, 1)
    want = action_head_of(mean, obs, 0.4, 2.0, 0.2, 45.0, True)
    assert not np.array_equal(want, mean)  # the head changes something
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], want)
    np.testing.assert_array_equal(SB3Policy(params, path, "ppo").act(core), want)
    np.testing.assert_array_equal(common.Validator(params, 3, "ppo").actions(model, obs), want)


def test_training_episodes_are_truncated_at_max_episode_steps(workspace):
    """training.<algo>.max_episode_steps ends that algorithm's training episodes early as a
    time-limit truncation (SB3 bootstraps the value from terminal_observation); a value at or
    above env.max_steps, or None, leaves env.max_steps; validation/evaluation params are never
    touched."""
    base = tiny_params(workspace)
    ppo_cfg = base.training.ppo.model_copy(update={"max_episode_steps": 8})
    p = base.model_copy(update={"training": base.training.model_copy(update={"ppo": ppo_cfg})})
    tp = common.training_env_params(p, "ppo")
    assert tp.env.max_steps == 8 and p.env.max_steps == 30
    assert tp.hash() != p.hash() and tp.training == p.training
    assert common.training_env_params(p, "dqn").env.max_steps == 30  # dqn: None
    for n in (None, 30, 200):
        cfg = base.training.ppo.model_copy(update={"max_episode_steps": n})
        q = base.model_copy(update={"training": base.training.model_copy(update={"ppo": cfg})})
        assert common.training_env_params(q, "ppo").env.max_steps == 30
        assert q.training_episode_steps("ppo") == 30
    env = SatAvoidVecEnv(tp, 3, reward_set="train", split="train", seed=5)
    env.reset()
    for step in range(1, 9):
        obs, _, done, infos = env.step(np.zeros((3, 3)))
        if step < 8:
            assert not done.any()  # the threat arrives at step ~20: nothing ends before 8
    assert done.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True and info["episode"]["l"] == 8
        assert info["terminal_observation"].shape == obs.shape[1:]


def test_training_shows_a_progress_bar(tmp_path, capsys, monkeypatch):
    """verbose training draws one bar over the budget (steps, rate, ETA), validation lines
    above it."""
    monkeypatch.chdir(tmp_path)
    params = tiny_params(tmp_path)
    ppo.train(params, out_dir=tmp_path / "out", work_dir=tmp_path / "w", verbose=True)
    cap = capsys.readouterr()
    assert "train[ppo]" in cap.err and "100%" in cap.err and "step/s" in cap.err
    assert "val success=" in cap.out  # the validation lines print above the bar
