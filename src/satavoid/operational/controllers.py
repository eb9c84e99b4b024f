"""Classical controllers of the operational profile, pure functions of what each may know.

Every controller takes a `CdmSeries` (what the operator sees: per CDM the miss vector, the
relative velocity, the combined covariance, the Pc, and the agent's own STM block from
each CDM time to TCA) and returns burns dv (N, K, 3), one per CDM time (zero: none).
- `no_action`: never manoeuvres.
- `rule_based`: the operational rule; it reads only the last CDM at least rule_cutoff_h
  before TCA: if its Pc > pc_threshold, the least delta-v burn at that CDM that brings that
  CDM's Pc to pc_target * plan_margin.
- `impulsive`: at the first CDM with Pc > pc_threshold (it reads the CDMs in order and
  stops there), the least burn that moves that CDM's in-plane miss to impulsive_miss_m.
- `optimal`: an oracle that knows the final CDM: the least burn, over every CDM time, that
  brings the final CDM's Pc to pc_target * plan_margin (none if it is already below
  pc_target): a lower bound for any single- or multi-burn controller meeting that target in
  the linear model (one burn: the cheapest time; several burns: their effects add
  linearly, and splitting a shift over times costs at least the cheapest time's burn).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satavoid.operational.burns import grid_cost_mps, min_norm_burn, ray_exit_grid


@dataclass(frozen=True)
class CdmSeries:
    t_cdm_s: np.ndarray  # (K,)
    t_tca_s: float
    r_rel_m: np.ndarray  # (N, K, 3)
    v_rel_mps: np.ndarray  # (N, 3)
    cov_m2: np.ndarray  # (N, K, 3, 3)
    pc: np.ndarray  # (N, K)
    stm_rv: np.ndarray  # (N, K, 3, 3)
    hbr_m: float

    @classmethod
    def from_events(cls, ev, hbr_m: float) -> CdmSeries:
        return cls(ev.tl.t_cdm_s, ev.tl.t_tca_s, ev.r_rel, ev.v_rel, ev.cov, ev.pc, ev.stm_rv,
                   float(hbr_m))

    @property
    def shape(self):
        return self.pc.shape


def cutoff_index(t_cdm_s, t_tca_s, cutoff_h: float) -> int:
    """The last CDM at least cutoff_h before TCA."""
    ok = np.flatnonzero(t_tca_s - np.asarray(t_cdm_s) >= cutoff_h * 3600.0 - 1e-6)
    return int(ok[-1])


def no_action(s: CdmSeries, cfg) -> np.ndarray:
    return np.zeros(s.shape + (3,))


def _burn_at(s: CdmSeries, rows, k, **kw) -> np.ndarray:
    return min_norm_burn(s.r_rel_m[rows, k], s.v_rel_mps[rows], s.stm_rv[rows, k],
                         **kw).dv_mps


def rule_based(s: CdmSeries, cfg) -> np.ndarray:
    dv = np.zeros(s.shape + (3,))
    k = cutoff_index(s.t_cdm_s, s.t_tca_s, cfg.rule_cutoff_h)
    rows = np.flatnonzero(s.pc[:, k] > cfg.pc_threshold)
    if len(rows):
        dv[rows, k] = _burn_at(s, rows, k, cov_m2=s.cov_m2[rows, k], hbr_m=s.hbr_m,
                               pc_target=cfg.pc_target * cfg.plan_margin,
                               n_dir=cfg.solver_directions)
    return dv


def impulsive(s: CdmSeries, cfg) -> np.ndarray:
    dv = np.zeros(s.shape + (3,))
    alert = s.pc > cfg.pc_threshold
    rows = np.flatnonzero(alert.any(axis=1))
    first = np.argmax(alert[rows], axis=1)
    for k in np.unique(first):
        rk = rows[first == k]
        dv[rk, k] = _burn_at(s, rk, k, miss_m=cfg.impulsive_miss_m, n_dir=cfg.solver_directions)
    return dv


def optimal(s: CdmSeries, cfg) -> np.ndarray:
    n, K = s.shape
    dv = np.zeros((n, K, 3))
    f = K - 1
    rows = np.flatnonzero(s.pc[:, f] > cfg.pc_target)
    if not len(rows):
        return dv
    target = cfg.pc_target * cfg.plan_margin
    # the set Pc > target of the final CDM does not depend on the burn time: its ray exits
    # on the direction grid are found once, each time's cost on that grid picks the time
    # (ties: the earliest), and the full search (grid + golden section) runs at that time
    grid = ray_exit_grid(s.r_rel_m[rows, f], s.v_rel_mps[rows], s.cov_m2[rows, f], s.hbr_m,
                         target, cfg.solver_directions)
    cost = np.stack([grid_cost_mps(grid, s.stm_rv[rows, k]) for k in range(K)], axis=1)
    kb = np.argmin(cost, axis=1)
    for k in np.unique(kb):
        rk = rows[kb == k]
        dv[rk, k] = min_norm_burn(s.r_rel_m[rk, f], s.v_rel_mps[rk], s.stm_rv[rk, k],
                                  cov_m2=s.cov_m2[rk, f], hbr_m=s.hbr_m, pc_target=target,
                                  n_dir=cfg.solver_directions).dv_mps
    return dv


CONTROLLERS = {"no_action": no_action, "rule_based": rule_based, "impulsive": impulsive,
               "optimal": optimal}
