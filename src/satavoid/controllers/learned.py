"""Learned policies: a stable-baselines3 PPO or DQN checkpoint acting on the observation.

The policy acts deterministically (model.predict(obs, deterministic=True)) on
`satavoid.env.observation.observe(core)`, batched over the core's episodes.

Two heads, one function each:
- `sample_head(params, algo)`: what the TRAINING env does with a raw policy sample
  (SatAvoidVecEnv via ActionHeadVecEnv): PPO's Gaussian sample goes through
  `satavoid.env.action.deadband(a, training.ppo.action_deadband)`; DQN's index through
  `dqn_action_table(a0)`, the paper's discrete set {0, +-a0 e_x, +-a0 e_y, +-a0 e_z}.
- `action_head(params, algo)`: what `model.predict` output becomes (validation,
  evaluation, the MLflow pyfunc). A PPO model is a `satavoid.controllers.policies.
  DeadbandPolicy`: its predict already applies the whole head (a saved model is the whole
  policy: plain `PPO.load` + the gymnasium env fly what the pipeline evaluated), so its head
  is the [-1, 1] clip; DQN's is the action table.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from satavoid.controllers.base import Controller
from satavoid.env.action import PPO_HEAD_KWARGS, action_head_of

ALGOS = ("ppo", "dqn")
PRODUCER = {"ppo": "dvc repro train_ppo", "dqn": "dvc repro train_dqn"}


def dqn_action_table(a0: float) -> np.ndarray:
    """The 7 discrete DQN actions (7, 3): 0, +a0 ex, -a0 ex, +a0 ey, -a0 ey, +a0 ez, -a0 ez."""
    a0 = float(a0)
    table = np.zeros((7, 3))
    for axis in range(3):
        table[1 + 2 * axis, axis] = a0
        table[2 + 2 * axis, axis] = -a0
    return table


def table_head(table: np.ndarray) -> Callable[..., np.ndarray]:
    """Discrete action k -> table[k]."""
    return lambda out, obs=None: table[np.asarray(out).reshape(-1).astype(np.int64)]


def sample_head(params, algo: str) -> Callable[..., np.ndarray]:
    """(raw policy sample (training rollouts: PPO Gaussian samples or DQN indices), the
    observation it was drawn on) -> throttle (n, 3) in [-1, 1]."""
    if algo == "dqn":
        return table_head(dqn_action_table(params.training.dqn.a0))
    if algo == "ppo":
        head = [getattr(params.training.ppo, k) for k in PPO_HEAD_KWARGS]
        return lambda out, obs=None: action_head_of(np.asarray(out, dtype=float).reshape(-1, 3),
                                                    obs, *head)
    raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")


def action_head(params, algo: str) -> Callable[..., np.ndarray]:
    """`model.predict` output -> throttle (n, 3) in [-1, 1]: DQN's action table; for PPO
    the clip only (DeadbandPolicy.predict has applied the whole head)."""
    if algo == "dqn":
        return table_head(dqn_action_table(params.training.dqn.a0))
    if algo == "ppo":
        return lambda out, obs=None: np.clip(np.asarray(out, dtype=float).reshape(-1, 3),
                                             -1.0, 1.0)
    raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")


def policy_actions(model, head, obs: np.ndarray) -> np.ndarray:
    """The deterministic action of an SB3 model through its action head."""
    out, _ = model.predict(obs, deterministic=True)
    return head(out)


def default_model_path(algo: str) -> Path:
    """models/<algo>/model.zip (docs/contracts.md), relative to the working directory."""
    return Path("models") / algo / "model.zip"


class SB3Policy(Controller):
    def __init__(self, params, model_path: str | Path | None = None, algo: str = "ppo",
                 device: str = "cpu"):
        if algo not in ALGOS:
            raise ValueError(f"unknown algo {algo!r}; expected one of {ALGOS}")
        self.params = params
        self.algo = algo
        self.name = algo
        path = Path(model_path) if model_path is not None else default_model_path(algo)
        if not path.exists():
            raise FileNotFoundError(
                f"{algo.upper()} model file {path} not found; it is produced by the "
                f"train_{algo} stage (`{PRODUCER[algo]}`)"
            )
        self.model_path = path
        from satavoid.controllers.model_spec import check_model
        from satavoid.determinism import deterministic_torch

        self.spec = check_model(path, params, algo)  # ModelSpecError naming what differs

        deterministic_torch(params.training.torch_threads)  # byte-identical evaluations
        if algo == "ppo":
            from stable_baselines3 import PPO as Algo
        else:
            from stable_baselines3 import DQN as Algo
        self.model = Algo.load(str(path), device=device)
        self.head = action_head(params, algo)

    def act(self, core) -> np.ndarray:
        from satavoid.env.observation import observe

        return policy_actions(self.model, self.head, observe(core))
