"""Collision probability in the evaluation: the eval split's conjunctions, their CDMs, and
the Pc of what each controller flew.

- `threat_encounters(params, blueprints)`: every planned threat conjunction of the split on
  the no-action trajectory: both objects' states at the planned TCA (propagated with the
  core's force model, the state-transition matrix alongside), their covariances there
  (satavoid.env.knowledge: class covariance at epoch, STM, process noise) and the 2-D Pc
  (`satavoid.risk.pc_foster`, hard-body radius risk.hbr_m or the blueprint's r_eff).
  An episode's `pc_initial` combines its threats: 1 - prod(1 - Pc_k).
- `write_cdms(...)`: one CCSDS CDM (508.0-B-1) per conjunction, KVN and/or XML.
- `RiskTracker`: per control step, the Pc of the top threat (the approaching object with the
  smallest projected miss, as the controller knows it) for the telemetry, and per object the
  Pc at its last sample before its closest approach (t* within two control intervals), from
  which an episode's `pc_final` is combined: the Pc of the trajectory the controller flew.

Pc is computed from what the controller knows (the estimates with env.knowledge:
estimated, the truth otherwise) and the propagated covariances; collisions stay judged on
the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from satavoid.astro import dynamics as D
from satavoid.config import Params
from satavoid.env.core import approaching
from satavoid.env.knowledge import class_covariance
from satavoid.evaluation.bound import episode_table
from satavoid.fileio import remove_path, replace_path
from satavoid.risk.covariance import inertial_to_rtn
from satavoid.risk.pc import pc_foster
from satavoid.risk.stm import propagate_covariance, propagate_with_stm
from satavoid.scenario.blueprint import Blueprint

PC_METHOD = "FOSTER-1992"  # CCSDS COLLISION_PROBABILITY_METHOD for the 2-D integral
MIN_REL_SPEED_MPS = 1e-6  # below: the 2-D model is undefined (pc_3d); the pair is skipped


def hbr(params: Params, bp: Blueprint) -> float:
    return float(params.risk.hbr_m) if params.risk.hbr_m is not None else float(bp.r_eff_m)


def combine(pcs) -> float:
    """Probability of at least one collision among independent conjunctions."""
    pcs = np.asarray(pcs, dtype=float)
    return float(1.0 - np.prod(1.0 - pcs)) if pcs.size else 0.0


@dataclass
class Encounter:
    """One planned threat conjunction on the no-action trajectory (ECI, SI)."""

    episode: int
    blueprint_id: str
    threat: int  # k-th threat of the blueprint
    debris: int  # its debris index
    norad: int | None
    tca_s: float  # elapsed time of the TCA
    tca_utc: str
    r_agent_m: np.ndarray
    v_agent_mps: np.ndarray
    r_debris_m: np.ndarray
    v_debris_mps: np.ndarray
    cov_agent: np.ndarray  # (6, 6) ECI
    cov_debris: np.ndarray
    hbr_m: float
    pc: float

    @property
    def miss_m(self) -> float:
        return float(np.linalg.norm(self.r_debris_m - self.r_agent_m))


def _utc(epoch_utc: str, t_s: float) -> str:
    t = datetime.fromisoformat(epoch_utc).replace(tzinfo=UTC) + timedelta(seconds=float(t_s))
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3]


def threat_encounters(params: Params, blueprints: list[Blueprint],
                      episodes: np.ndarray | None = None) -> list[Encounter]:
    """Every planned threat conjunction of `blueprints` (module docstring)."""
    ph = params.physics
    fm = D.force_model_from(ph)
    rk = params.risk
    out: list[Encounter] = []
    for i, bp in enumerate(blueprints):
        if not bp.collision_course:
            continue
        table = episode_table(params, bp)
        for k, (j, tca) in enumerate(zip(bp.threat_index, bp.threat_tca_s)):
            j, tca = int(j), float(tca)
            n = max(1, int(math.ceil(tca / ph.integration_step_s)))
            r0 = np.stack([bp.agent_r_m, bp.debris_r_m[j]])
            v0 = np.stack([bp.agent_v_mps, bp.debris_v_mps[j]])
            traj = propagate_with_stm(r0, v0, np.array([tca]), table, ph.ephemeris_grid_s, fm,
                                      tca / n, method="rk4")
            ca, qa = class_covariance(params, rk.agent_class, r0[:1], v0[:1])
            cd, qd = class_covariance(params, rk.debris_class, r0[1:], v0[1:])
            cov = propagate_covariance(traj.phi, np.concatenate([ca, cd]), np.array([tca]),
                                       np.array([qa, qd]))[0]
            r, v = traj.r_m[0], traj.v_mps[0]
            h = hbr(params, bp)
            pc = float(pc_foster(r[1] - r[0], v[1] - v[0], cov[0, :3, :3] + cov[1, :3, :3],
                                 h))
            norad = int(bp.debris_norad[j]) if len(bp.debris_norad) else None
            out.append(Encounter(
                episode=int(episodes[i]) if episodes is not None else i,
                blueprint_id=bp.blueprint_id, threat=k, debris=j, norad=norad, tca_s=tca,
                tca_utc=_utc(bp.epoch_utc, tca), r_agent_m=r[0], v_agent_mps=v[0],
                r_debris_m=r[1], v_debris_mps=v[1], cov_agent=cov[0], cov_debris=cov[1],
                hbr_m=h, pc=pc))
    return out


def pc_initial(encounters: list[Encounter], n_episodes: int) -> np.ndarray:
    """Per episode, the no-action Pc combined over its planned threats."""
    per: list[list[float]] = [[] for _ in range(n_episodes)]
    for e in encounters:
        per[e.episode].append(e.pc)
    return np.array([combine(p) for p in per])


# ----------------------------------------------------------------------------- CDMs
def encounter_cdm(params: Params, bp: Blueprint, e: Encounter):
    from satavoid.risk.cdm import make_cdm

    rk = params.risk
    debris_id = f"{e.norad:05d}" if e.norad is not None else f"SYN{e.debris:03d}"
    return make_cdm(
        e.r_agent_m, e.v_agent_mps, inertial_to_rtn(e.cov_agent, e.r_agent_m, e.v_agent_mps),
        e.r_debris_m, e.v_debris_mps,
        inertial_to_rtn(e.cov_debris, e.r_debris_m, e.v_debris_mps),
        tca=e.tca_utc, creation_date=_utc(bp.epoch_utc, 0.0),  # reproducible: no wall clock
        originator=rk.cdm.originator, message_id=f"{bp.blueprint_id}-T{e.threat}",
        object1={"object_designator": "SATAVOID-AGENT", "catalog_name": "NONE",
                 "object_name": f"AGENT {bp.blueprint_id}",
                 "international_designator": "UNKNOWN", "maneuverable": "YES",
                 "ephemeris_name": "NONE", "covariance_method": "DEFAULT"},
        object2={"object_designator": debris_id,
                 "catalog_name": "SATCAT" if e.norad is not None else "NONE",
                 "object_name": f"DEBRIS {e.debris}", "international_designator": "UNKNOWN",
                 "maneuverable": "NO", "ephemeris_name": "NONE",
                 "covariance_method": "DEFAULT"},
        collision_probability=e.pc, collision_probability_method=PC_METHOD,
        ref_frame="GCRF",
    )


def write_cdms(params: Params, blueprints: list[Blueprint], encounters: list[Encounter],
               out_dir: str | Path) -> list[Path]:
    """One CDM per encounter, in each of risk.cdm.formats, into out_dir (replaced whole)."""
    from satavoid.fileio import atomic_write_text
    from satavoid.risk.cdm import write_kvn, write_xml

    out = Path(out_dir)
    tmp = out.with_name(f"{out.name}.tmp")
    remove_path(tmp)
    tmp.mkdir(parents=True)
    by_id = {bp.blueprint_id: bp for bp in blueprints}
    files = []
    for e in encounters:
        cdm = encounter_cdm(params, by_id[e.blueprint_id], e)
        for fmt in params.risk.cdm.formats:
            text = write_xml(cdm) if fmt == "xml" else write_kvn(cdm)
            name = f"{e.blueprint_id}-T{e.threat}.{fmt}"
            files.append(atomic_write_text(tmp / name, text).name)
    replace_path(tmp, out)
    return [out / f for f in files]


# ----------------------------------------------------------------------------- tracking
class RiskTracker:
    """Pc along a batch of episodes run on one BatchedCore (built with track_risk=True)."""

    def __init__(self, core, params: Params):
        if core.knowledge is None:
            raise ValueError("RiskTracker needs a BatchedCore built with track_risk=True")
        self.core = core
        self.hbr = np.array([hbr(params, bp) if bp is not None else 0.0
                             for bp in core.blueprints])
        self.horizon_s = params.env.threat_horizon_s
        self.pc_last = np.zeros((core.B, core.N))
        self.window_s = 2.0 * core.ctrl_s

    def _pc(self, rows, cols, rel_r, rel_v, t_star) -> np.ndarray:
        core = self.core
        if len(rows) == 0:
            return np.zeros(0)
        rr, vv = rel_r[rows, cols], rel_v[rows, cols]
        ok = np.linalg.norm(vv, axis=1) > MIN_REL_SPEED_MPS
        out = np.zeros(len(rows))
        if ok.any():
            covs = core.knowledge.combined_position_cov(rows[ok], core.t[rows[ok]]
                                                        + t_star[rows[ok], cols[ok]], cols[ok])
            out[ok] = pc_foster(rr[ok], vv[ok], covs, self.hbr[rows[ok]])
        return out

    def step(self) -> np.ndarray:
        """After a core.step: the top threat's Pc per episode (0 when nothing approaches)."""
        core = self.core
        rel_r, rel_v, d, t_star, miss, _ = core.geometry_full()
        app = approaching(d, t_star, self.horizon_s) & core.mask
        key = np.where(app, miss, np.inf)
        top = np.argmin(key, axis=1)
        has = np.isfinite(key[np.arange(core.B), top])
        rows = np.flatnonzero(has)
        pc_top = np.zeros(core.B)
        pc_top[rows] = self._pc(rows, top[rows], rel_r, rel_v, t_star)
        near = app & (t_star <= self.window_s)
        nr, nc = np.nonzero(near)
        if len(nr):
            self.pc_last[nr, nc] = self._pc(nr, nc, rel_r, rel_v, t_star)
        return pc_top

    def pc_final(self) -> np.ndarray:
        return 1.0 - np.prod(1.0 - self.pc_last, axis=1)


__all__ = ["Encounter", "RiskTracker", "combine", "encounter_cdm", "pc_initial",
           "threat_encounters", "write_cdms"]
