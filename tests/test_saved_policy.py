"""A saved policy is the policy (issue 18, item 5): plain SB3 `PPO.load` stepping
`gymnasium.make("satavoid/SatAvoid-v0")` deterministically flies exactly the episodes the
pipeline's evaluator flew, batched, for the same model."""

from __future__ import annotations

import os

import gymnasium
import numpy as np
import pandas as pd
import pytest
import torch
from stable_baselines3 import PPO

import satavoid  # noqa: F401  (registers satavoid/SatAvoid-v0)
from satavoid.config import parse_params
from satavoid.controllers.model_spec import ModelSpecError, check_model, save_model
from satavoid.controllers.policies import DeadbandPolicy
from satavoid.env.action import PPO_HEAD_KWARGS, action_head_of
from satavoid.env.observation import threat_gate
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.evaluation import evaluate
from satavoid.scenario.store import build_all, load_split
from satavoid.training import ppo

EPISODES = 12


@pytest.fixture(scope="module", params=[(None, None, False), (3.0, None, False),
                                        (3.0, 45.0, True)],
                ids=["no-gate", "gate-3", "gate-3-urgency-45-plane"])
def trained(tmp_path_factory, request):
    d = tmp_path_factory.mktemp("saved_policy")
    old = os.getcwd()
    os.chdir(d)
    try:
        params = parse_params({
            "env": {"max_steps": 40, "obs_debris": 4, "relative_slots": None},
            "scenario": {"max_debris": 4, "n_debris": [2, 4],
                         "train": {"seed": 1, "episodes": 4},
                         "validation": {"seed": 2, "episodes": 2},
                         "eval": {"seed": 3, "episodes": EPISODES}},
            "training": {"ppo": {"n_envs": 2, "n_steps": 64, "batch_size": 32,
                                 "net_arch": [32, 32], "threat_gate": request.param[0],
                                 "urgency_tca_s": request.param[1],
                                 "encounter_plane": request.param[2]}},
            "evaluation": {"controllers": ["ppo"], "batch_size": 5, "telemetry": False},
            "tracking": {"tracking_uri": f"sqlite:///{d}/mlflow.db"},
        })
        build_all(params, d / "bp", progress=False)
        # a policy as training builds and saves it (make_model, save_model), its action
        # layer scaled so the outputs spread over the throttle: some inside the deadband
        env = ppo.spec(params).wrap_env(SatAvoidVecEnv(params, 2, split="train", seed=1))
        model = ppo.make_model(params, env)
        torch.manual_seed(5)
        with torch.no_grad():
            model.policy.action_net.weight.normal_(0.0, 0.1)
        save_model(model, d / "models" / "ppo" / "model.zip", params, "ppo")
        evaluate.run(params, blueprint_dir=d / "bp", models_dir=d / "models",
                     metrics_path=d / "out" / "metrics.json",
                     headline_path=d / "out" / "headline.json",
                     episodes_path=d / "out" / "episodes.parquet",
                     telemetry_dir=d / "out" / "telemetry", cdm_dir=d / "out" / "cdm",
                     log_mlflow=False, progress=False)
        yield params, d
    finally:
        os.chdir(old)


def test_plain_ppo_load_reproduces_the_evaluated_episodes(trained):
    params, d = trained
    episodes = pd.read_parquet(d / "out" / "episodes.parquet").set_index("episode")
    model = PPO.load(str(d / "models" / "ppo" / "model.zip"), device="cpu")  # plain SB3
    assert isinstance(model.policy, DeadbandPolicy)
    assert model.policy.action_deadband == 0.05
    assert model.policy.threat_gate == params.training.ppo.threat_gate
    assert model.policy.urgency_tca_s == params.training.ppo.urgency_tca_s
    env = gymnasium.make("satavoid/SatAvoid-v0", params=params)
    coasting = thrusting = 0
    for bp in load_split(params, "eval", d / "bp"):
        obs, info = env.reset(options={"blueprint": bp})
        steps, done = 0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            if model.policy.threat_gate is not None and not threat_gate(obs, 3.0)[0]:
                assert np.all(action == 0.0)  # the gate (in the model) closed
            coasting += int(np.sum(action == 0.0))
            thrusting += int(np.sum(action != 0.0))
            obs, _, term, trunc, info = env.step(action)
            steps, done = steps + 1, term or trunc
        row = episodes.loc[bp.index]
        assert row.blueprint_id == bp.blueprint_id
        assert (info["outcome"], steps) == (row.outcome, row.steps), bp.blueprint_id
        assert info["delta_v_cum_mps"] == row.delta_v_mps, bp.blueprint_id  # bit for bit
        assert env.unwrapped.core.fuel0[0] - info["fuel_kg"] == row.fuel_used_kg
    assert coasting > 0 and thrusting > 0  # the deadband (in the model) zeroed some components


def test_deterministic_actions_do_not_depend_on_the_batch(trained):
    """torch picks matmul kernels by batch size: the policy predicts row by row."""
    _, d = trained
    model = PPO.load(str(d / "models" / "ppo" / "model.zip"), device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(97, model.observation_space.shape[0])).astype(np.float32)
    batch, _ = model.predict(obs, deterministic=True)
    single = np.stack([model.predict(o, deterministic=True)[0] for o in obs])
    assert np.array_equal(batch, single)
    raw = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0]).mode()
    raw = np.clip(raw.detach().numpy(), -1, 1)
    pol = model.policy
    # the whole head on the batched mode (its last bits differ from the row-by-row predict)
    want = action_head_of(raw, obs, *(getattr(pol, k) for k in PPO_HEAD_KWARGS))
    np.testing.assert_allclose(batch, want, rtol=1e-5, atol=1e-6)
    closed = np.zeros(len(obs), bool) if pol.threat_gate is None else ~threat_gate(
        obs, pol.threat_gate)
    assert np.all(batch[closed] == 0.0)
    if not pol.encounter_plane:  # the deadband's exact zeros survive the rest of the head
        inside = (np.abs(raw) <= 0.05) | closed[:, None]
        assert inside.any() and np.all(batch[inside] == 0.0)
        assert np.all(np.sign(batch[~inside]) == np.sign(raw[~inside]))


def test_the_row_by_row_ops_are_sb3s_own_mode_bit_for_bit(trained):
    """The deterministic path calls the MLP's ops per row instead of SB3's distribution
    objects: the same bits as SB3's `_predict` of each row alone, on the pipeline's model
    (it is taken there) and on one with ReLU; a module of another kind falls back."""
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    _, d = trained
    model = PPO.load(str(d / "models" / "ppo" / "model.zip"), device="cpu")
    torch.manual_seed(3)
    relu = DeadbandPolicy(model.observation_space, model.action_space, lambda _: 1e-3,
                          net_arch=[16, 8], activation_fn=torch.nn.ReLU)
    rng = np.random.default_rng(1)
    for pol in (model.policy, relu):
        assert pol._row_ops() is not None
        obs = torch.as_tensor(rng.normal(0, 3, size=(64, pol.observation_space.shape[0]))
                              .astype(np.float32))
        with torch.no_grad():
            got = pol._predict(obs, deterministic=True)
            want = torch.cat([ActorCriticPolicy._predict(pol, obs[i:i + 1], True)
                              for i in range(len(obs))])
        assert got.dtype == want.dtype and torch.equal(got, want)
    pol = model.policy
    saved = pol.mlp_extractor.policy_net
    try:
        pol.mlp_extractor.policy_net = torch.nn.Sequential(torch.nn.Identity(), *saved)
        assert pol._row_ops() is None  # SB3's own path: the same actions
        with torch.no_grad():
            assert torch.equal(pol._predict(obs[:5], True), torch.cat(
                [ActorCriticPolicy._predict(pol, obs[i:i + 1], True) for i in range(5)]))
    finally:
        pol.mlp_extractor.policy_net = saved


def test_a_model_without_the_head_in_it_is_refused(trained, tmp_path):
    """A zip of the previous spec version (deadband outside the model) must be retrained."""
    import json
    import zipfile

    params, d = trained
    src = d / "models" / "ppo" / "model.zip"
    old = tmp_path / "old.zip"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(old, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "satavoid.json":
                spec = json.loads(data)
                spec["spec_version"] = 1
                data = json.dumps(spec).encode()
            zout.writestr(item, data)
    check_model(src, params, "ppo")
    with pytest.raises(ModelSpecError, match="deadband now lives in the model"):
        check_model(old, params, "ppo")


def test_deadband_kwarg_is_validated():
    from gymnasium import spaces

    box = spaces.Box(-1, 1, (3,), np.float32)
    with pytest.raises(ValueError, match="action_deadband"):
        DeadbandPolicy(box, box, lambda _: 1e-3, action_deadband=1.0)
