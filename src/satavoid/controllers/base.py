"""One interface for every controller: batched over the episodes of a BatchedCore.

A controller sees the core's state (perfect knowledge, as in the paper's setting) or, for
learned policies, the observation built from it, and returns actions in [-1, 1]^3 (the
commanded acceleration as a fraction of physics.max_thrust_mps2, in physics.thrust_frame).
"""

from __future__ import annotations

import numpy as np


class Controller:
    name: str = "controller"

    def reset(self, core, slots: np.ndarray) -> None:
        """Called after `core.load(slots, ...)`: forget any per-episode memory of those slots."""

    def act(self, core) -> np.ndarray:
        """Actions (core.B, 3) for the current state of every episode in the core."""
        raise NotImplementedError


class NoAction(Controller):
    name = "no_action"

    def act(self, core) -> np.ndarray:
        return np.zeros((core.B, 3))
