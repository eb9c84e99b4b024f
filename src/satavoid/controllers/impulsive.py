"""Impulsive delta-v planner baseline (paper, "Impulsive Delta-v Planner").

Derivation and conventions (ours where the paper is silent):

- Target: the nearest debris among the approaching ones (t_star > 0 in the linearised
  relative motion; padding slots excluded), by current distance. With no approaching
  object the planner coasts.
- r_rel, v_rel: debris minus agent. Closest approach t* = -(r_rel . v_rel) / |v_rel|^2,
  clamped to [min_time_s, horizon_s]. Projected miss vector (debris minus agent at t*):
  m = r_rel + v_rel t*.
- Required clearance d_req = clearance_factor * r_eff. If |m| >= d_req: nothing to do.
- Otherwise the agent holds a constant acceleration a (ECI) perpendicular to v_rel. The
  relative position then evolves as r_rel + v_rel t - a t^2 / 2 (the agent's acceleration
  enters the debris-minus-agent vector with a minus sign), so the miss grows fastest for
  a along -m_perp: the agent moves away from where the debris will be. Since a is
  perpendicular to v_rel the time of closest approach does not move, and the new miss is
  |m| + |a| t*^2 / 2; setting it to d_req gives |a| = 2 (d_req - |m|) / t*^2 (the paper's
  a_perp = 2 d_req / t*^2 for a zero projected miss). m_perp is m minus its component along
  v_rel (equal to m unless t* was clamped). If m_perp vanishes (an exactly head-on
  encounter) the direction is the agent's radial unit vector made perpendicular to v_rel
  (the orbit normal if v_rel is radial).
- Saturation: the action is a / max_thrust; its magnitude is capped at 1 (the thrust
  authority, T_max <-> |action| = 1) with its direction kept, so it always lies in the box.
- Hold: the burn is held, unchanged in ECI (re-expressed in the commanded frame every step
  when physics.thrust_frame is "rtn"), for ceil(t*/dt) control steps, dt = core.ctrl_s,
  counting the step at which it was planned. After the hold the planner re-evaluates.
  The per-episode memory (steps left, held ECI action) is cleared by reset(core, slots).
"""

from __future__ import annotations

import numpy as np

from satavoid.controllers.base import Controller
from satavoid.controllers.rule_based import to_command_frame

DEGENERATE_M = 1e-6  # a perpendicular miss below this (m) has no usable direction


def _perp_unit(x: np.ndarray, v_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x minus its component along v_hat, normalised; also its norm before normalising."""
    p = x - np.sum(x * v_hat, axis=-1, keepdims=True) * v_hat
    n = np.linalg.norm(p, axis=-1)
    return np.divide(p, n[:, None], out=np.zeros_like(p), where=n[:, None] > 0), n


def plan_burn(core, cfg):
    """One plan per episode from the current state.

    Returns (need (B,) bool, action_eci (B, 3) with |action| <= 1, hold_steps (B,) int,
    target (B,) debris index or -1, t_star (B,) clamped, miss (B,) |m|, d_req (B,)).
    """
    B = core.B
    rows = np.arange(B)
    if core.N == 0:
        z = np.zeros(B)
        return (np.zeros(B, bool), np.zeros((B, 3)), np.zeros(B, np.int64),
                np.full(B, -1), z, np.full(B, np.inf), cfg.clearance_factor * core.r_eff)
    d, t_star, _, _ = core.geometry()
    approaching = core.mask & (t_star > 0)
    d_app = np.where(approaching, d, np.inf)
    j = np.argmin(d_app, axis=1)
    has = np.isfinite(d_app[rows, j])
    rel_r, rel_v = core.relative()
    r, v = rel_r[rows, j], rel_v[rows, j]
    vv = np.maximum(np.sum(v * v, axis=1), 1e-300)
    t = np.clip(-np.sum(r * v, axis=1) / vv, cfg.min_time_s, cfg.horizon_s)
    m = r + v * t[:, None]
    miss = np.linalg.norm(m, axis=1)
    d_req = cfg.clearance_factor * core.r_eff
    need = has & (miss < d_req)

    v_hat = v / np.sqrt(vv)[:, None]
    direction, n_perp = _perp_unit(-m, v_hat)
    bad = n_perp < DEGENERATE_M
    if bad.any():
        rad = core.agent_r / np.linalg.norm(core.agent_r, axis=1, keepdims=True)
        alt, n_alt = _perp_unit(rad, v_hat)
        normal = np.cross(core.agent_r, core.agent_v)
        alt2, _ = _perp_unit(normal, v_hat)
        alt = np.where((n_alt > 1e-6)[:, None], alt, alt2)
        direction = np.where(bad[:, None], alt, direction)

    mag = 2.0 * np.maximum(d_req - miss, 0.0) / (t * t) / core.params.physics.max_thrust_mps2
    action = direction * np.minimum(mag, 1.0)[:, None]
    action = np.where(need[:, None], action, 0.0)
    dt = core.ctrl_s
    hold = np.ceil(t / dt - 1e-9).astype(np.int64)
    hold = np.where(need, np.maximum(hold, 1), 0)
    return need, action, hold, np.where(has, j, -1), t, miss, d_req


class ImpulsiveController(Controller):
    name = "impulsive"

    def __init__(self, params):
        self.params = params
        self.cfg = params.controllers.impulsive
        self._left: np.ndarray | None = None  # control steps of the current burn still to go
        self._held: np.ndarray | None = None  # the held ECI action

    def _ensure(self, B: int) -> None:
        if self._left is None or len(self._left) != B:
            self._left = np.zeros(B, dtype=np.int64)
            self._held = np.zeros((B, 3))

    def reset(self, core, slots) -> None:
        self._ensure(core.B)
        slots = np.atleast_1d(np.asarray(slots, dtype=np.int64))
        self._left[slots] = 0
        self._held[slots] = 0.0

    def act(self, core) -> np.ndarray:
        self._ensure(core.B)
        holding = self._left > 0
        if not holding.all():
            need, action, hold, _, _, _, _ = plan_burn(core, self.cfg)
            new = ~holding & need
            self._held = np.where(new[:, None], action, np.where(holding[:, None],
                                                                 self._held, 0.0))
            self._left = np.where(new, hold, self._left)
        out = np.where((self._left > 0)[:, None], self._held, 0.0)
        self._left = np.maximum(self._left - 1, 0)
        return np.clip(to_command_frame(core, out), -1.0, 1.0)
