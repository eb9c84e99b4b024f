"""The learned policies' action head: policy output -> commanded throttle in [-1, 1]^3.

`deadband(a, width)`: per component, sign(a) max(|a| - width, 0) / (1 - width). It is
continuous, maps [-1, 1] onto [-1, 1], and is exactly zero for |a| <= width, so a Gaussian
policy (SB3 PPO) can coast: without it the deterministic action (the Gaussian's mean) is
never exactly zero and thrust leaks on every step, the paper's coast bonus (step dv <
reward.coast_threshold_mps, a throttle of 0.33%) is out of reach, and fuel is spent on every
one of the episode's 1,000 steps. The same function runs in training (SatAvoidVecEnv), in
validation and in evaluation (SB3Policy); width 0 is the identity (the paper's head).
Physics is unchanged: the core still clips and flies whatever throttle it is given.
"""

from __future__ import annotations

import numpy as np


def deadband(a: np.ndarray, width: float) -> np.ndarray:
    a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
    if width <= 0.0:
        return a
    if not width < 1.0:
        raise ValueError(f"deadband width must be in [0, 1), got {width}")
    return np.sign(a) * np.maximum(np.abs(a) - width, 0.0) / (1.0 - width)
