"""Classical controllers of the operational profile, pure functions of what each may know.

Every controller takes a `CdmSeries` (what the operator sees: per CDM and threat the miss
vector, the relative velocity, the combined covariance, the Pc, the event's combined Pc
1 - prod(1 - Pc_i), and the agent's own STM block from each CDM time to TCA) and returns
burns dv (N, K, 3), one per CDM time (zero: none).
- `no_action`: never manoeuvres.
- `rule_based`: the operational rule; it reads only the last CDM at least rule_cutoff_h
  before TCA: if its combined Pc > pc_threshold, the least delta-v burn at that CDM that
  brings that CDM's combined Pc (so every threat's Pc) to pc_target * plan_margin.
- `rule_final_cdm`: the same rule decided at the final CDM (8 h before TCA with the
  default timeline): it never misses and never manoeuvres without need (both are judged on
  the final CDM), at the cost of the shortest lead time and a costlier late burn; a
  learned controller that may act at any CDM is measured against it too.
- `impulsive`: at the first CDM where any threat's Pc > pc_threshold (it reads the CDMs in
  order and stops there), the least burn that moves the in-plane miss of every alerting
  threat inside impulsive_miss_m to impulsive_miss_m.
- `optimal`: an oracle that knows the final CDMs: the least burn, over every CDM time, that
  brings the final combined Pc to pc_target * plan_margin (none if it is already below
  pc_target): for one threat a lower bound for any single- or multi-burn controller
  meeting that target in the linear model (one burn: the cheapest time; several burns:
  their effects add linearly, and splitting a shift over times costs at least the
  cheapest time's burn). With several threats the burn is `burns.min_norm_burn_multi`
  (near-least), at the CDM time that is cheapest for the threat that needs the most.
Events with one threat take exactly the one-threat code path (the [1, 1] profile's
results do not change); several threats use `burns.min_norm_burn_multi` /
`burns.miss_burn_multi`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satavoid.operational.burns import (
    grid_cost_mps,
    min_norm_burn,
    min_norm_burn_multi,
    miss_burn_multi,
    ray_exit_grid,
)
from satavoid.operational.scenario import combined_pc


@dataclass(frozen=True)
class CdmSeries:
    t_cdm_s: np.ndarray  # (K,)
    t_tca_s: float
    r_rel_m: np.ndarray  # (N, M, K, 3) per threat
    v_rel_mps: np.ndarray  # (N, M, 3)
    cov_m2: np.ndarray  # (N, M, K, 3, 3)
    pc_threat: np.ndarray  # (N, M, K) (0: inactive threat slot)
    active: np.ndarray  # (N, M) bool
    stm_rv: np.ndarray  # (N, K, 3, 3)
    hbr_m: float

    @classmethod
    def from_events(cls, ev, hbr_m: float) -> CdmSeries:
        return cls(ev.tl.t_cdm_s, ev.tl.t_tca_s, ev.r_rel, ev.v_rel, ev.cov, ev.pc_threat,
                   ev.active, ev.stm_rv, float(hbr_m))

    @property
    def pc(self) -> np.ndarray:  # (N, K) combined
        return combined_pc(self.pc_threat, axis=1)

    @property
    def single(self) -> np.ndarray:  # (N,) bool: events with one threat
        return self.active.sum(axis=1) == 1

    @property
    def shape(self):
        return self.pc_threat.shape[::2]


def cutoff_index(t_cdm_s, t_tca_s, cutoff_h: float) -> int:
    """The last CDM at least cutoff_h before TCA."""
    ok = np.flatnonzero(t_tca_s - np.asarray(t_cdm_s) >= cutoff_h * 3600.0 - 1e-6)
    return int(ok[-1])


def no_action(s: CdmSeries, cfg) -> np.ndarray:
    return np.zeros(s.shape + (3,))


def _burn_at(s: CdmSeries, rows, k, **kw) -> np.ndarray:
    return min_norm_burn(s.r_rel_m[rows, 0, k], s.v_rel_mps[rows, 0], s.stm_rv[rows, k],
                         **kw).dv_mps


def _multi_at(s: CdmSeries, rows, k_pc, k_burn, target, cfg) -> np.ndarray:
    """Near-least burns at CDM time k_burn bringing CDM k_pc's combined Pc to target."""
    return min_norm_burn_multi(s.r_rel_m[rows, :, k_pc], s.v_rel_mps[rows], s.stm_rv[rows, k_burn],
                               s.cov_m2[rows, :, k_pc], s.active[rows], s.hbr_m, target,
                               cfg.solver_directions)


def rule_based(s: CdmSeries, cfg) -> np.ndarray:
    return _rule_at(s, cfg, cutoff_index(s.t_cdm_s, s.t_tca_s, cfg.rule_cutoff_h))


def rule_final_cdm(s: CdmSeries, cfg) -> np.ndarray:
    """The operational rule decided at the final CDM instead of rule_cutoff_h before TCA:
    what acting on the best information, with the shortest lead time, buys."""
    return _rule_at(s, cfg, s.shape[1] - 1)


def _rule_at(s: CdmSeries, cfg, k: int) -> np.ndarray:
    """The rule's decision at CDM k: if its combined Pc > pc_threshold, the least burn at
    t_k bringing it to pc_target * plan_margin."""
    dv = np.zeros(s.shape + (3,))
    go = s.pc[:, k] > cfg.pc_threshold
    target = cfg.pc_target * cfg.plan_margin
    rows = np.flatnonzero(go & s.single)
    if len(rows):
        dv[rows, k] = _burn_at(s, rows, k, cov_m2=s.cov_m2[rows, 0, k], hbr_m=s.hbr_m,
                               pc_target=target, n_dir=cfg.solver_directions)
    rows = np.flatnonzero(go & ~s.single)
    if len(rows):
        dv[rows, k] = _multi_at(s, rows, k, k, target, cfg)
    return dv


def impulsive(s: CdmSeries, cfg) -> np.ndarray:
    dv = np.zeros(s.shape + (3,))
    alert_t = s.pc_threat > cfg.pc_threshold  # (N, M, K)
    alert = alert_t.any(axis=1)
    rows = np.flatnonzero(alert.any(axis=1))
    first = np.argmax(alert[rows], axis=1)
    for k in np.unique(first):
        rk = rows[first == k]
        at = alert_t[rk, :, k]  # (n, M) the threats alerting at that CDM
        one = at.sum(axis=1) == 1
        if one.all() and at[:, 0].all():  # one threat alerting, slot 0 (the [1, 1] path)
            dv[rk, k] = _burn_at(s, rk, k, miss_m=cfg.impulsive_miss_m,
                                 n_dir=cfg.solver_directions)
            continue
        for i in range(at.shape[1]):
            ri = rk[one & at[:, i]]
            if len(ri):
                dv[ri, k] = min_norm_burn(s.r_rel_m[ri, i, k], s.v_rel_mps[ri, i],
                                          s.stm_rv[ri, k], miss_m=cfg.impulsive_miss_m,
                                          n_dir=cfg.solver_directions).dv_mps
        rm = rk[~one]
        if len(rm):
            r, v = s.r_rel_m[rm, :, k], s.v_rel_mps[rm]
            inside = np.zeros(at[~one].shape, bool)
            for i in range(at.shape[1]):
                e = np.linalg.norm(r[:, i] - np.sum(r[:, i] * v[:, i], -1, keepdims=True)
                                   * v[:, i] / np.sum(v[:, i] ** 2, -1, keepdims=True), axis=-1)
                inside[:, i] = e < cfg.impulsive_miss_m
            dv[rm, k] = miss_burn_multi(r, v, s.stm_rv[rm, k], at[~one] & inside,
                                        cfg.impulsive_miss_m, cfg.solver_directions)
    return dv


def optimal(s: CdmSeries, cfg) -> np.ndarray:
    n, K = s.shape
    dv = np.zeros((n, K, 3))
    f = K - 1
    target = cfg.pc_target * cfg.plan_margin
    need = s.pc[:, f] > cfg.pc_target
    rows = np.flatnonzero(need & s.single)
    if len(rows):
        # the set Pc > target of the final CDM does not depend on the burn time: its ray
        # exits on the direction grid are found once, each time's cost on that grid picks
        # the time (ties: the earliest), and the full search (grid + golden section) runs
        # at that time
        grid = ray_exit_grid(s.r_rel_m[rows, 0, f], s.v_rel_mps[rows, 0], s.cov_m2[rows, 0, f],
                             s.hbr_m, target, cfg.solver_directions)
        cost = np.stack([grid_cost_mps(grid, s.stm_rv[rows, k]) for k in range(K)], axis=1)
        kb = np.argmin(cost, axis=1)
        for k in np.unique(kb):
            rk = rows[kb == k]
            dv[rk, k] = min_norm_burn(s.r_rel_m[rk, 0, f], s.v_rel_mps[rk, 0], s.stm_rv[rk, k],
                                      cov_m2=s.cov_m2[rk, 0, f], hbr_m=s.hbr_m,
                                      pc_target=target, n_dir=cfg.solver_directions).dv_mps
    rows = np.flatnonzero(need & ~s.single)
    if len(rows):
        # burn time: the cheapest for the threat needing the largest single-threat burn
        # (a lower bound of the combined problem at each time); then the two cheapest
        # times are solved and the smaller burn kept
        cost = np.zeros((len(rows), K))
        for i in range(s.active.shape[1]):
            sub = np.flatnonzero(s.active[rows, i] & (s.pc_threat[rows, i, f] > target))
            if not len(sub):
                continue
            rs = rows[sub]
            grid = ray_exit_grid(s.r_rel_m[rs, i, f], s.v_rel_mps[rs, i], s.cov_m2[rs, i, f],
                                 s.hbr_m, target, cfg.solver_directions)
            ci = np.stack([grid_cost_mps(grid, s.stm_rv[rs, k]) for k in range(K)], axis=1)
            cost[sub] = np.maximum(cost[sub], ci)
        order = np.argsort(cost, axis=1, kind="stable")[:, :2]  # (n, 2) times
        rr = np.concatenate([rows, rows])
        kk = np.concatenate([order[:, 0], order[:, 1]])
        b = min_norm_burn_multi(s.r_rel_m[rr, :, f], s.v_rel_mps[rr], s.stm_rv[rr, kk],
                                s.cov_m2[rr, :, f], s.active[rr], s.hbr_m, target,
                                cfg.solver_directions).reshape(2, len(rows), 3)
        pick = np.argmin(np.linalg.norm(b, axis=-1), axis=0)  # ties: the cheaper-bound time
        n_ = np.arange(len(rows))
        dv[rows, order[n_, pick]] = b[pick, n_]
    return dv


CONTROLLERS = {"no_action": no_action, "rule_based": rule_based,
               "rule_final_cdm": rule_final_cdm, "impulsive": impulsive, "optimal": optimal}
