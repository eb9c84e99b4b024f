"""Learned policies: a stable-baselines3 PPO or DQN checkpoint acting on the observation.

The policy acts deterministically (model.predict(obs, deterministic=True)) on
`satavoid.env.observation.observe(core)`, batched over the core's episodes. PPO outputs the
action directly (commanded frame, [-1, 1]^3); DQN outputs an index into
`dqn_action_table(a0)`, the paper's discrete set {0, +-a0 e_x, +-a0 e_y, +-a0 e_z}.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from satavoid.controllers.base import Controller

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
        from satavoid.training.common import deterministic_torch

        deterministic_torch(params.training.torch_threads)  # byte-identical evaluations
        if algo == "ppo":
            from stable_baselines3 import PPO as Algo
        else:
            from stable_baselines3 import DQN as Algo
        self.model = Algo.load(str(path), device=device)
        self.table = dqn_action_table(params.training.dqn.a0) if algo == "dqn" else None

    def act(self, core) -> np.ndarray:
        from satavoid.env.observation import observe

        obs = observe(core)
        action, _ = self.model.predict(obs, deterministic=True)
        action = np.asarray(action)
        if self.algo == "dqn":
            a = self.table[action.reshape(-1).astype(np.int64)]
        else:
            a = action.reshape(core.B, 3).astype(float)
        return np.clip(a, -1.0, 1.0)
