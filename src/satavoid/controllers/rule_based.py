"""Risk-aware rule-based baseline (paper, "Risk-aware rule-based controller").

For every debris i (padding slots excluded):

    rho_i = sigmoid(alpha_d r_eff / d_i + alpha_tau (tau_crit - tau_i) / tau_crit)
    T     = T_max rho_{i*} [u_{i*} + beta v_hat_{i*}],   i* = argmax_i rho_i

Conventions (the paper leaves them open or contradicts itself; these are ours):

- d_i: current distance; tau_i: time to closest approach of the linearised relative motion,
  `t_star` of `BatchedCore.geometry()`, for an approaching object (t_star > 0). A receding
  object (t_star = 0: the closest approach is behind it) has tau_i = +inf, i.e. the time term
  takes its limit -inf and rho_i = sigmoid(-inf) = 0: receding objects are never at risk and
  never chosen as i* over an approaching one. (Reading "no time term" as a zero time term
  instead would give every receding object rho >= 0.5 and let it outrank an approaching
  object with tau > tau_crit, so the controller would ignore a threat until tau ~ tau_crit.)
- u_i: unit vector from the debris to the agent (AWAY from the debris; the paper's
  nomenclature table, which overrides the "toward the debris" of its Methods text).
- v_hat_i: unit velocity of the debris relative to the agent, (v_debris - v_agent) / |.|.
  The paper calls beta a "damping gain": thrusting along v_debris - v_agent drives the
  agent's velocity towards the debris' and so damps the relative velocity (the other sign,
  v_agent - v_debris of the nomenclature table, would raise the closing speed). For an
  approaching object v_hat points roughly from the debris to the agent, like u.
- T_max corresponds to an action of magnitude 1, so action = rho [u + beta v_hat], then
  clipped component-wise to [-1, 1]^3 in the commanded frame (physics.thrust_frame).
- Trigger: thrust only when the chosen object is approaching and d_{i*} < trigger_distance_
  factor * r_eff or tau_{i*} < tau_crit; otherwise coast (zero action).
"""

from __future__ import annotations

import numpy as np

from satavoid.astro.dynamics import rtn_basis
from satavoid.controllers.base import Controller


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Logistic function without overflow (exact 0 and 1 at -inf and +inf)."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(x, dtype=float)))


def to_command_frame(core, a_eci: np.ndarray) -> np.ndarray:
    """Express ECI vectors (B, 3) in the commanded thrust frame of the core.

    "eci": unchanged; "rtn": components on the agent's (R, T, N) rows, a_rtn = basis @ a_eci
    (the inverse of what the core applies).
    """
    if core.params.physics.thrust_frame == "rtn":
        basis = rtn_basis(core.agent_r, core.agent_v)
        return np.einsum("bij,bj->bi", basis, a_eci)
    return np.asarray(a_eci, dtype=float)


def _unit(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, n, out=np.zeros_like(x), where=n > 0)


def risk_scores(core, cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rho, tau, d), each (B, N): risk per debris, time to CA (inf if receding), distance."""
    d, t_star, _, _ = core.geometry()
    approaching = core.mask & (t_star > 0)
    tau = np.where(approaching, t_star, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_d = cfg.alpha_d * core.r_eff[:, None] / d  # masked: d = inf -> 0
        x_t = cfg.alpha_tau * (cfg.tau_crit_s - tau) / cfg.tau_crit_s
    rho = np.where(approaching, sigmoid(x_d + np.where(approaching, x_t, 0.0)), 0.0)
    return rho, tau, d


class RuleBasedController(Controller):
    name = "rule_based"

    def __init__(self, params):
        self.params = params
        self.cfg = params.controllers.rule_based

    def thrust_eci(self, core) -> tuple[np.ndarray, np.ndarray]:
        """Unclipped ECI action rho [u + beta v_hat] (B, 3) and the trigger flags (B,)."""
        cfg = self.cfg
        rho, tau, d = risk_scores(core, cfg)
        B = core.B
        rows = np.arange(B)
        if core.N == 0:
            return np.zeros((B, 3)), np.zeros(B, dtype=bool)
        i = np.argmax(rho, axis=1)
        rel_r, rel_v = core.relative()  # debris minus agent
        u = _unit(-rel_r[rows, i])  # debris -> agent
        v_hat = _unit(rel_v[rows, i])  # debris relative to agent
        rho_i, tau_i, d_i = rho[rows, i], tau[rows, i], d[rows, i]
        approaching = np.isfinite(tau_i)
        trigger = approaching & ((d_i < cfg.trigger_distance_factor * core.r_eff)
                                 | (tau_i < cfg.tau_crit_s))
        a = rho_i[:, None] * (u + cfg.beta * v_hat)
        return np.where(trigger[:, None], a, 0.0), trigger

    def act(self, core) -> np.ndarray:
        a_eci, _ = self.thrust_eci(core)
        return np.clip(to_command_frame(core, a_eci), -1.0, 1.0)
