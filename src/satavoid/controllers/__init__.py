"""Controllers and their registry: `make_controller(name, params, model_path=None)`."""

from __future__ import annotations

from pathlib import Path

from satavoid.controllers.base import Controller, NoAction
from satavoid.controllers.impulsive import ImpulsiveController
from satavoid.controllers.learned import SB3Policy, dqn_action_table
from satavoid.controllers.rule_based import RuleBasedController

CONTROLLER_NAMES = ("no_action", "rule_based", "impulsive", "ppo", "dqn", "optimal")


def make_controller(name: str, params, model_path: str | Path | None = None) -> Controller:
    """A fresh controller by registry key.

    model_path is used by the learned policies (ppo, dqn; default models/<name>/model.zip)
    and ignored by the others.
    """
    if name == "no_action":
        return NoAction()
    if name == "rule_based":
        return RuleBasedController(params)
    if name == "impulsive":
        return ImpulsiveController(params)
    if name in ("ppo", "dqn"):
        return SB3Policy(params, model_path, algo=name)
    if name == "optimal":
        from satavoid.controllers.optimal import OptimalController

        return OptimalController(params)
    raise ValueError(f"unknown controller {name!r}; known controllers: "
                     f"{', '.join(CONTROLLER_NAMES)}")


__all__ = ["CONTROLLER_NAMES", "Controller", "ImpulsiveController", "NoAction",
           "RuleBasedController", "SB3Policy", "dqn_action_table", "make_controller"]
