"""The learned policies' action head: policy output -> commanded throttle in [-1, 1]^3.

`deadband(a, width)`: per component, sign(a) max(|a| - width, 0) / (1 - width). It is
continuous, maps [-1, 1] onto [-1, 1], and is exactly zero for |a| <= width, so a Gaussian
policy (SB3 PPO) can coast: without it the deterministic action (the Gaussian's mean) is
never exactly zero and thrust leaks on every step, the paper's coast bonus (step dv <
reward.coast_threshold_mps, a throttle of 0.33%) is out of reach, and fuel is spent on every
one of the episode's 1,000 steps. The same function runs in training (SatAvoidVecEnv), in
validation and in evaluation (SB3Policy); width 0 is the identity (the paper's head).
Physics is unchanged: the core still clips and flies whatever throttle it is given.

`gated(a, obs, miss_factor)`: the conjunction gate (training.ppo.threat_gate): the throttle
where `satavoid.env.observation.threat_gate(obs, miss_factor)` holds, zero elsewhere. A
policy under it can thrust only while a conjunction closer than miss_factor collision radii
is predicted (an action mask read from the observation, as a safety shield would): it
learns how to dodge, never to burn when nothing threatens, and it stops burning once the
predicted miss has cleared the gate. miss_factor None: the throttle unchanged.

`authority(obs, scale, urgency_tca_s)`: the throttle authority, per observation row.
`scale` (training.ppo.action_scale) alone: a constant. With urgency_tca_s = T
(training.ppo.urgency_tca_s) it grows as the top threat's time to closest approach t
shrinks: clip(T / t, scale, 1). The miss a burn buys is about (delta-v) x t, so a fine
throttle that builds a dodge from small increments at t ~ 200 s (the trained warning) still
reaches the same miss per step when the warning is short: at t <= T the whole of
physics.max_thrust_mps2. None: the constant `scale`.

`encounter_plane(a, obs)`: the throttle without its component along the top threat's
relative velocity (the observation's unit vector, in the RTN thrust frame), clipped to
[-1, 1]: to first order a burn along the relative velocity only shifts the time of closest
approach, not the miss, so that component is fuel spent for nothing (an operator
manoeuvres in the encounter plane). No threat shown: the throttle unchanged.

`action_head_of(a, obs, width, miss_factor, scale, urgency_tca_s, plane)`: PPO's whole head
(training.ppo: action_deadband, threat_gate, action_scale, urgency_tca_s, encounter_plane,
the names in PPO_HEAD_KWARGS): deadband, gate, encounter plane, then times the authority
(1: the paper's full throttle).
"""

from __future__ import annotations

import numpy as np

from satavoid.env.observation import threat_direction, threat_gate, threat_tca_s

# PPO's action-head settings: training.ppo.<name>, DeadbandPolicy's kwargs of the same
# names (saved in the model zip) and the model spec's recorded keys, in one list
PPO_HEAD_KWARGS = ("action_deadband", "threat_gate", "action_scale", "urgency_tca_s",
                   "encounter_plane")


def deadband(a: np.ndarray, width: float) -> np.ndarray:
    a = np.clip(np.asarray(a, dtype=float), -1.0, 1.0)
    if width <= 0.0:
        return a
    if not width < 1.0:
        raise ValueError(f"deadband width must be in [0, 1), got {width}")
    return np.sign(a) * np.maximum(np.abs(a) - width, 0.0) / (1.0 - width)


def gated(a: np.ndarray, obs, miss_factor: float | None) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if miss_factor is None:
        return a
    if obs is None:
        raise ValueError("the conjunction gate needs the observation the action was taken on")
    open_ = threat_gate(obs, miss_factor).reshape(a.shape[:-1] + (1,))
    return np.where(open_, a, 0.0)


def authority(obs, scale: float, urgency_tca_s: float | None) -> np.ndarray | float:
    """The throttle authority: `scale`, or per observation row (n, 1)
    clip(urgency_tca_s / tca, scale, 1) with tca the top threat's time to closest approach
    (`threat_tca_s`; no approaching threat: `scale`)."""
    if urgency_tca_s is None:
        return float(scale)
    if obs is None:
        raise ValueError("the urgency authority needs the observation the action was taken on")
    tca = threat_tca_s(obs)
    with np.errstate(divide="ignore"):
        ratio = np.where(tca > 0.0, float(urgency_tca_s) / np.maximum(tca, 1e-300), 0.0)
    return np.clip(ratio, float(scale), 1.0)[:, None]


def encounter_plane(a: np.ndarray, obs) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if obs is None:
        raise ValueError("the encounter-plane head needs the observation the action was "
                         "taken on")
    u = threat_direction(obs).reshape(a.shape)
    along = np.sum(a * u, axis=-1, keepdims=True)
    return np.clip(a - along * u, -1.0, 1.0)


def action_head_of(a, obs, deadband_width: float, miss_factor: float | None,
                   scale: float = 1.0, urgency_tca_s: float | None = None,
                   plane: bool = False) -> np.ndarray:
    """PPO's whole action head, one function for training samples and saved policies:
    deadband, the conjunction gate, the encounter plane, then the throttle authority."""
    out = gated(deadband(a, deadband_width), obs, miss_factor)
    if plane:
        out = encounter_plane(out, obs)
    auth = authority(obs, scale, urgency_tca_s)  # a float, or per row (n, 1)
    return out * (auth if np.isscalar(auth) else auth.reshape(out.shape[:-1] + (1,)))
