"""The CDM sequence of operational events as CCSDS 508.0-B-1 KVN messages.

One message per CDM of an event (`scenario.Events`): object 1 the agent, object 2 the
threat, each with its CDM mean position at TCA and its (true) velocity, in GCRF (the
profile's ECI axes); the RTN position covariance is that CDM's covariance rotated into each
object's own RTN frame (so `cdm.pc_inputs` rotates it back exactly); the velocity block is
zero (the 2-D Pc the profile uses has no velocity uncertainty, and none is modelled). TCA is
`epoch_utc + warning_h`, CREATION_DATE the CDM's own time on the event's timeline (never the
wall clock), COLLISION_PROBABILITY the event's no-action Pc on that CDM (`Events.pc`, Foster
2-D). File names: `E<event, 6 digits>-C<CDM number, 2 digits>.kvn`.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from satavoid.fileio import atomic_write_text
from satavoid.risk.cdm import Cdm, make_cdm, write_kvn
from satavoid.risk.covariance import inertial_to_rtn

PC_METHOD = "FOSTER-1992"  # as satavoid.evaluation.risk_eval.PC_METHOD


def utc(epoch_utc: str, t_s: float) -> str:
    """The CCSDS epoch text (millisecond precision) of t_s seconds after epoch_utc."""
    t = datetime.fromisoformat(epoch_utc).replace(tzinfo=UTC) + timedelta(seconds=float(t_s))
    return t.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3]


def cdm_name(event: int, k: int) -> str:
    return f"E{int(event):06d}-C{int(k):02d}.kvn"


def _cov6(cov3_eci, r_m, v_mps) -> np.ndarray:
    c = np.zeros((6, 6))
    c[:3, :3] = inertial_to_rtn(cov3_eci, r_m, v_mps)
    c[:3, :3] = 0.5 * (c[:3, :3] + c[:3, :3].T)  # exact symmetry for the reader's check
    return c


def event_cdms(cfg, ev, j: int, originator: str = "SATAVOID") -> list[Cdm]:
    """The K CDMs of event row j of `ev` (an `Events` batch of the profile `cfg`)."""
    tl = ev.tl
    e = int(ev.index[j])
    tca = utc(cfg.epoch_utc, tl.t_tca_s)
    out = []
    for k in range(tl.n_cdm):
        ra, rt = ev.mean_agent[j, k], ev.mean_threat[j, k]
        va, vt = ev.agent_v_tca[j], ev.threat_v_tca[j]
        to_tca_h = (tl.t_tca_s - tl.t_cdm_s[k]) / 3600.0
        cdm = make_cdm(
            ra, va, _cov6(ev.cov_agent[j, k], ra, va), rt, vt, _cov6(ev.cov_threat[j, k], rt, vt),
            tca=tca, creation_date=utc(cfg.epoch_utc, tl.t_cdm_s[k]), originator=originator,
            message_id=f"SATAVOID-OPS-E{e:06d}-C{k:02d}",
            object1={"object_designator": "SATAVOID-AGENT", "catalog_name": "NONE",
                     "object_name": f"GEO AGENT SLOT {ev.slot_lon_deg[j]:.3f}E",
                     "international_designator": "UNKNOWN", "maneuverable": "YES"},
            object2={"object_designator": f"OPS-THREAT-{e:06d}", "catalog_name": "NONE",
                     "object_name": f"THREAT {e}", "international_designator": "UNKNOWN",
                     "maneuverable": "NO"},
            collision_probability=float(ev.pc[j, k]), collision_probability_method=PC_METHOD,
            ref_frame="GCRF",
            comments=[f"satavoid operational profile, seed {cfg.seed}, event {e}, CDM {k + 1} "
                      f"of {tl.n_cdm}, {to_tca_h:g} h before TCA",
                      "no-action Pc (2-D, hard-body radius "
                      f"{cfg.hbr_m:g} m); velocity covariance not modelled (zero)"],
        )
        out.append(cdm)
    return out


def write_event_cdms(cfg, ev, out_dir, originator: str = "SATAVOID") -> list[Path]:
    """Every CDM of every event of `ev` as KVN into out_dir (each file written atomically)."""
    out = Path(out_dir)
    paths = []
    for j in range(ev.n):
        for k, cdm in enumerate(event_cdms(cfg, ev, j, originator)):
            paths.append(atomic_write_text(out / cdm_name(ev.index[j], k), write_kvn(cdm)))
    return paths
