"""Periodic validation of a policy on the validation split (see training.common)."""

from __future__ import annotations

import numpy as np

from satavoid.config import Params
from satavoid.controllers.learned import action_head, policy_actions
from satavoid.env.core import COLLISION, BatchedCore
from satavoid.env.observation import observe
from satavoid.scenario.generator import ScenarioGenerator

VALIDATION_COLUMNS = ("timesteps", "stage", "success_rate", "avg_delta_v_mps", "avg_reward")


# --------------------------------------------------------------------------- validation
_BLUEPRINTS: dict[tuple[str, int], list] = {}


def validation_blueprints(params: Params, episodes: int) -> list:
    """The first `episodes` blueprints of the validation split (cached per params)."""
    key = (params.hash(), int(episodes))
    if key not in _BLUEPRINTS:
        _BLUEPRINTS[key] = ScenarioGenerator(params).build_split("validation", int(episodes))
    return _BLUEPRINTS[key]


class Validator:
    """Deterministic batched validation of a model on the validation split (eval reward)."""

    def __init__(self, params: Params, episodes: int, algo: str):
        self.params = params
        self.blueprints = validation_blueprints(params, episodes)
        self.head = action_head(params, algo)
        self.core = BatchedCore(params, len(self.blueprints), "eval")

    def actions(self, model, obs: np.ndarray) -> np.ndarray:
        return policy_actions(model, self.head, obs)

    def run(self, model) -> dict[str, float]:
        core = self.core
        n = core.B
        core.load(np.arange(n), self.blueprints)
        ret = np.zeros(n)
        for _ in range(self.params.env.max_steps):
            if not core.active.any():
                break
            res = core.step(self.actions(model, observe(core)))
            ret += res.reward  # zero for the episodes already over
        success = core.outcome != COLLISION
        return {
            "success_rate": float(success.mean()),
            "avg_delta_v_mps": float(core.dv_cum.mean()),
            "avg_reward": float(ret.mean()),
            "collisions": int((~success).sum()),
            "episodes": int(n),
        }


def _better(row: dict, best: dict | None) -> bool:
    if best is None:
        return True
    return ((row["success_rate"], -row["avg_delta_v_mps"])
            > (best["success_rate"], -best["avg_delta_v_mps"]))
