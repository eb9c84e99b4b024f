"""What is known about each object: covariances along an episode and, with
`env.knowledge: estimated`, the estimates a controller sees.

Every object of a blueprint has a 6x6 covariance at epoch from its class (`risk.classes`,
a diagonal RTN covariance; `risk.agent_class` for the agent, `risk.debris_class` for the
debris), propagated along its no-thrust trajectory with the simulator's own state-transition
matrix plus white-acceleration process noise (`satavoid.risk.stm`). The agent's covariance
follows its nominal (slot) trajectory: a manoeuvre moves the mean, not the uncertainty's
shape, at the accuracy this model has.

With `env.knowledge: estimated`, each debris' estimate differs from its truth by an error
drawn once per episode from its covariance at epoch (a numpy Generator seeded by the
blueprint's seed, index and a fixed salt, so a replay is bit-identical) and carried along by
the state-transition matrix: the estimate is a consistent alternative trajectory, its error
distributed as the propagated covariance (less the process noise). The agent knows its own
state. Collisions, rewards and metrics are judged on the truth.

Covariances and error offsets are kept on a node grid of `risk.stm_step_s` and interpolated
linearly in time (a convex combination of PSD matrices stays PSD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from satavoid.astro import dynamics as D
from satavoid.config import Params
from satavoid.risk.stm import propagate_covariance, propagate_with_stm, rtn_covariance
from satavoid.scenario.blueprint import Blueprint

KNOWLEDGE_SALT = 0x6B6E6F77  # "know": the estimate errors' own stream per blueprint


def class_covariance(params: Params, cls: str, r_m: np.ndarray, v_mps: np.ndarray):
    """(6x6 ECI covariances (..., 6, 6), process noise q) of objects of class `cls` at
    states (..., 3)."""
    c = params.risk.classes[cls]
    # the sigmas are Hill-frame (rotating RTN) deviations: an along-track position error then
    # rides along the orbit, as an ephemeris error does, instead of a shift with the inertial
    # velocity unchanged (which a diagonal non-rotating RTN covariance would imply and which
    # turns along-track into radial error within hours); CDMs are written non-rotating
    cov = rtn_covariance(np.asarray(c.sigma_position_rtn_m), np.asarray(c.sigma_velocity_rtn_mps),
                         r_m, v_mps, rotating=True)
    return cov, float(c.process_noise_mps2)


def node_times(params: Params, duration_s: float) -> np.ndarray:
    """The covariance grid of an episode: 0, h, 2h, ... covering duration_s."""
    h = params.risk.stm_step_s
    return np.arange(int(math.ceil(duration_s / h)) + 1) * h


@dataclass
class EpisodeUncertainty:
    """Covariances of one episode's objects on the node grid (ECI)."""

    t_nodes_s: np.ndarray  # (K,)
    cov_agent: np.ndarray  # (K, 6, 6): the agent, along its nominal trajectory
    cov_debris: np.ndarray  # (K, n, 6, 6)
    phi_debris: np.ndarray  # (K, n, 6, 6): Phi(t_k, 0) of each debris
    cov0_debris: np.ndarray  # (n, 6, 6) at epoch

    def at(self, t_s: float, which: str = "debris") -> np.ndarray:
        """Covariance(s) at elapsed time t_s, linear between nodes (clamped at the ends)."""
        arr = self.cov_debris if which == "debris" else self.cov_agent
        k, w = _bracket(self.t_nodes_s, t_s)
        return (1.0 - w) * arr[k] + w * arr[k + 1]


def _bracket(t_nodes: np.ndarray, t_s):
    """Index k and weight w so that t = (1 - w) t_k + w t_{k+1}, clamped to the grid."""
    t = np.clip(np.asarray(t_s, dtype=float), t_nodes[0], t_nodes[-1])
    h = t_nodes[1] - t_nodes[0] if len(t_nodes) > 1 else 1.0
    k = np.minimum((t / h).astype(np.int64), len(t_nodes) - 2) if len(t_nodes) > 1 else 0 * t
    w = (t - t_nodes[k]) / h if len(t_nodes) > 1 else 0.0 * t
    return k, w


def episode_uncertainty(params: Params, bp: Blueprint, table: np.ndarray,
                        duration_s: float) -> EpisodeUncertainty:
    """Propagate the covariances of `bp`'s agent (nominal) and debris over the episode."""
    ph = params.physics
    t_nodes = node_times(params, duration_s)
    fm = D.force_model_from(ph)
    r0 = np.vstack([bp.agent_r_m[None], bp.debris_r_m])
    v0 = np.vstack([bp.agent_v_mps[None], bp.debris_v_mps])
    traj = propagate_with_stm(r0, v0, t_nodes, table, ph.ephemeris_grid_s, fm,
                              params.risk.stm_step_s, method="rk4")
    rk = params.risk
    cov_a0, q_a = class_covariance(params, rk.agent_class, r0[:1], v0[:1])
    cov_d0, q_d = class_covariance(params, rk.debris_class, r0[1:], v0[1:])
    cov0 = np.concatenate([cov_a0, cov_d0])
    q = np.array([q_a] + [q_d] * len(bp.debris_r_m))
    cov = propagate_covariance(traj.phi, cov0, t_nodes, q)
    return EpisodeUncertainty(t_nodes_s=t_nodes, cov_agent=cov[:, 0], cov_debris=cov[:, 1:],
                              phi_debris=traj.phi[:, 1:], cov0_debris=cov_d0)


def estimate_errors(bp: Blueprint, cov0: np.ndarray) -> np.ndarray:
    """Each debris' estimate error at epoch (n, 6), drawn from its covariance (seeded by the
    blueprint, so the same blueprint always gives the same estimates)."""
    rng = np.random.default_rng([int(bp.seed), int(bp.index), KNOWLEDGE_SALT])
    n = len(cov0)
    out = np.zeros((n, 6))
    for i in range(n):
        w, V = np.linalg.eigh(cov0[i])
        out[i] = V @ (np.sqrt(np.clip(w, 0.0, None)) * rng.standard_normal(6))
    return out


class CoreKnowledge:
    """Per-slot uncertainty of a BatchedCore; error offsets for env.knowledge: estimated."""

    def __init__(self, core):
        self.core = core
        self.unc: list[EpisodeUncertainty | None] = [None] * core.B
        K = len(node_times(core.params, core.duration_s))
        self.t_nodes = node_times(core.params, core.duration_s)
        self.delta = np.zeros((core.B, K, core.N, 6))  # estimate minus truth at the nodes
        self.cov_pos = np.zeros((core.B, K, core.N + 1, 3, 3))  # [agent, debris...] positions

    def load(self, slots) -> None:
        core = self.core
        for s in np.atleast_1d(slots):
            bp = core.blueprints[s]
            u = episode_uncertainty(core.params, bp, core.tables[s], core.duration_s)
            self.unc[s] = u
            n = bp.n_debris
            self.delta[s] = 0.0
            self.cov_pos[s] = 0.0
            self.cov_pos[s, :, 0] = u.cov_agent[:, :3, :3]
            self.cov_pos[s, :, 1:n + 1] = u.cov_debris[:, :, :3, :3]
            if core.estimated and n:
                e0 = estimate_errors(bp, u.cov0_debris)
                self.delta[s, :, :n] = np.einsum("knij,nj->kni", u.phi_debris, e0)

    def offsets(self, t_s: np.ndarray) -> np.ndarray:
        """Estimate minus truth of every debris (B, N, 6) at each slot's elapsed time."""
        k, w = _bracket(self.t_nodes, t_s)
        rows = np.arange(self.core.B)
        return ((1.0 - w)[:, None, None] * self.delta[rows, k]
                + w[:, None, None] * self.delta[rows, k + 1])

    def combined_position_cov(self, rows: np.ndarray, t_s: np.ndarray,
                              debris: np.ndarray) -> np.ndarray:
        """Agent + debris position covariance (n, 3, 3) for pairs (slot rows[i], debris
        debris[i]) at elapsed times t_s[i]."""
        rows = np.asarray(rows, dtype=np.int64)
        k, w = _bracket(self.t_nodes, t_s)
        j = np.asarray(debris, dtype=np.int64) + 1
        w = np.asarray(w)[:, None, None]
        agent = (1.0 - w) * self.cov_pos[rows, k, 0] + w * self.cov_pos[rows, k + 1, 0]
        deb = (1.0 - w) * self.cov_pos[rows, k, j] + w * self.cov_pos[rows, k + 1, j]
        return agent + deb
