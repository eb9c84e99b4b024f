"""The CDM sequence of operational events as CCSDS 508.0-B-1 KVN messages.

One message per CDM of an event (`scenario.Events`): object 1 the agent, object 2 the
threat, each with its CDM mean position at TCA and its (true) velocity, in GCRF (the
profile's ECI axes); the RTN position covariance is that CDM's covariance rotated into each
object's own RTN frame (so `cdm.pc_inputs` rotates it back exactly); the velocity block is
zero (the 2-D Pc the profile uses has no velocity uncertainty, and none is modelled). TCA is
`epoch_utc + warning_h`, CREATION_DATE the CDM's own time on the event's timeline (never the
wall clock), COLLISION_PROBABILITY the event's no-action Pc on that CDM (`Events.pc`, Foster
2-D). File names: `E<event, 6 digits>-C<CDM number, 2 digits>.kvn`.

Several threats (`operational.n_threats` max > 1): one CDM per threat and CDM time, object 2
that threat, COLLISION_PROBABILITY that threat's own Pc (the event's combined Pc in a
comment), files `E<event>-T<threat number, 1-based>-C<CDM number>.kvn`.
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


def cdm_name(event: int, k: int, threat: int | None = None) -> str:
    """threat: 0-based slot, None for the one-threat profile's names."""
    if threat is None:
        return f"E{int(event):06d}-C{int(k):02d}.kvn"
    return f"E{int(event):06d}-T{int(threat) + 1}-C{int(k):02d}.kvn"


def _cov6(cov3_eci, r_m, v_mps) -> np.ndarray:
    c = np.zeros((6, 6))
    c[:3, :3] = inertial_to_rtn(cov3_eci, r_m, v_mps)
    c[:3, :3] = 0.5 * (c[:3, :3] + c[:3, :3].T)  # exact symmetry for the reader's check
    return c


def event_cdms(cfg, ev, j: int, originator: str = "SATAVOID",
               threat: int | None = None) -> list[Cdm]:
    """The K CDMs of event row j of `ev` (an `Events` batch of the profile `cfg`) for threat
    slot `threat` (None: the one-threat profile, slot 0 with its historical names)."""
    tl = ev.tl
    e = int(ev.index[j])
    i = 0 if threat is None else int(threat)
    tag = "" if threat is None else f"-T{i + 1}"
    name = f"{e:06d}" if threat is None else f"{e:06d}-{i + 1}"
    tca = utc(cfg.epoch_utc, tl.t_tca_s)
    out = []
    for k in range(tl.n_cdm):
        ra, rt = ev.mean_agent[j, k], ev.mean_threat[j, i, k]
        va, vt = ev.agent_v_tca[j], ev.threat_v_tca[j, i]
        to_tca_h = (tl.t_tca_s - tl.t_cdm_s[k]) / 3600.0
        comments = [f"satavoid operational profile, seed {cfg.seed}, event {e}, CDM {k + 1} "
                    f"of {tl.n_cdm}, {to_tca_h:g} h before TCA",
                    "no-action Pc (2-D, hard-body radius "
                    f"{cfg.hbr_m:g} m); velocity covariance not modelled (zero)"]
        if threat is not None:
            comments.append(f"threat {i + 1} of {int(ev.n_threats[j])}; the event's combined "
                            f"no-action Pc 1 - prod(1 - Pc_i) is {float(ev.pc[j, k]):.6e}")
        cdm = make_cdm(
            ra, va, _cov6(ev.cov_agent[j, k], ra, va), rt, vt,
            _cov6(ev.cov_threat[j, i, k], rt, vt),
            tca=tca, creation_date=utc(cfg.epoch_utc, tl.t_cdm_s[k]), originator=originator,
            message_id=f"SATAVOID-OPS-E{e:06d}{tag}-C{k:02d}",
            object1={"object_designator": "SATAVOID-AGENT", "catalog_name": "NONE",
                     "object_name": f"GEO AGENT SLOT {ev.slot_lon_deg[j]:.3f}E",
                     "international_designator": "UNKNOWN", "maneuverable": "YES"},
            object2={"object_designator": f"OPS-THREAT-{name}", "catalog_name": "NONE",
                     "object_name": f"THREAT {e}" + ("" if threat is None else f" {i + 1}"),
                     "international_designator": "UNKNOWN", "maneuverable": "NO"},
            collision_probability=float(ev.pc_threat[j, i, k]),
            collision_probability_method=PC_METHOD, ref_frame="GCRF", comments=comments,
        )
        out.append(cdm)
    return out


def write_event_cdms(cfg, ev, out_dir, originator: str = "SATAVOID") -> list[Path]:
    """Every CDM of every event of `ev` as KVN into out_dir (each file written atomically):
    with several threat slots one CDM per active threat."""
    out = Path(out_dir)
    paths = []
    multi = ev.n_slots > 1
    for j in range(ev.n):
        for i in range(int(ev.n_threats[j])) if multi else [None]:
            for k, cdm in enumerate(event_cdms(cfg, ev, j, originator, i)):
                paths.append(atomic_write_text(out / cdm_name(ev.index[j], k, i),
                                               write_kvn(cdm)))
    return paths
