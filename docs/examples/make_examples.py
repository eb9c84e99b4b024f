"""Write the example CDMs of docs/examples/ (see README.md there). Deterministic: run it
again with the same params and code and the files come out byte-identical.

    .venv/bin/python docs/examples/make_examples.py [--params params.yaml]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from satavoid.astro import constants as C
from satavoid.config import load_params
from satavoid.evaluation.risk_eval import PC_METHOD, encounter_cdm, threat_encounters
from satavoid.risk.cdm import make_cdm, pc_inputs, write_kvn, write_xml
from satavoid.risk.pc import pc_foster
from satavoid.scenario.generator import ScenarioGenerator, gmst_deg

HERE = Path(__file__).resolve().parent
EVAL_INDEX = 10  # eval-00010: 334 m/s, 15 m planned miss


def _cov(sig_r, sig_v, corr) -> np.ndarray:
    """RTN 6x6 covariance from sigmas (R, T, N; RDOT, TDOT, NDOT) and {(i, j): rho}."""
    s = np.array([*sig_r, *sig_v], float)
    rho = np.eye(6)
    for (i, j), c in corr.items():
        rho[i, j] = rho[j, i] = c
    cov = rho * np.outer(s, s)
    assert np.linalg.eigvalsh(cov).min() > 0, "example covariance must be positive definite"
    return cov


def eval_example(params) -> list[Path]:
    """The pipeline's own CDM for one eval conjunction (what `satavoid evaluate` writes to
    risk.cdm.out_dir), in KVN and XML."""
    gen = ScenarioGenerator(params)
    bp = gen.draw(params.scenario.eval.seed, EVAL_INDEX, split="eval")
    (enc,) = threat_encounters(params, [bp])
    cdm = encounter_cdm(params, bp, enc)
    cdm.comments.append(f"satavoid example: the planned threat of eval blueprint "
                        f"{bp.blueprint_id} (risk_eval.encounter_cdm)")
    out = []
    for suffix, write in ((".kvn", write_kvn), (".xml", write_xml)):
        p = HERE / f"{bp.blueprint_id}-T0{suffix}"
        p.write_text(write(cdm), encoding="utf-8")
        out.append(p)
    return out


def crossing_example(params) -> Path:
    """A hand-built GEO conjunction: a station-kept GEO satellite at 19.2 deg E and a
    debris on a ~6 deg inclined orbit crossing it at ~320 m/s, 38 m miss."""
    tca = "2025-03-14T06:30:00.000"
    from datetime import datetime

    theta = math.radians(19.2 + gmst_deg(datetime.fromisoformat(tca)))
    vc = math.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M)
    rhat = np.array([math.cos(theta), math.sin(theta), 0.0])
    that = np.array([-math.sin(theta), math.cos(theta), 0.0])
    nhat = np.cross(rhat, that)
    r1, v1 = C.R_GEO_M * rhat, vc * that
    inc = 2.0 * math.asin(320.0 / (2.0 * vc))  # a node crossing at 320 m/s
    v2 = vc * (math.cos(inc) * that + math.sin(inc) * nhat) + 4.0 * rhat
    u = (v2 - v1) / np.linalg.norm(v2 - v1)
    e1 = rhat - (rhat @ u) * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    r2 = r1 + 30.0 * e1 + 23.0 * e2  # miss perpendicular to the relative velocity
    cov1 = _cov((25.0, 150.0, 30.0), (0.003, 0.002, 0.003), {(0, 1): 0.1, (0, 4): -0.8,
                                                               (1, 3): -0.6})
    cov2 = _cov((300.0, 1500.0, 250.0), (0.03, 0.02, 0.03), {(0, 1): -0.2, (0, 4): -0.8,
                                                               (1, 3): -0.5})
    meta1 = {"object_designator": "SATAVOID-EX1", "catalog_name": "NONE",
             "object_name": "EXAMPLE GEO SAT", "international_designator": "UNKNOWN",
             "maneuverable": "YES", "covariance_method": "CALCULATED",
             "extra": {"OBJECT_TYPE": "PAYLOAD"}}
    meta2 = {"object_designator": "SATAVOID-EX2", "catalog_name": "NONE",
             "object_name": "EXAMPLE DEBRIS", "international_designator": "UNKNOWN",
             "maneuverable": "NO", "covariance_method": "CALCULATED",
             "extra": {"OBJECT_TYPE": "DEBRIS"}}
    kw = dict(tca=tca, creation_date="2025-03-13T06:30:00.000", originator="SATAVOID",
              message_id="SATAVOID-EXAMPLE-GEO-CROSSING", object1=meta1, object2=meta2,
              ref_frame="EME2000")
    draft = make_cdm(r1, v1, cov1, r2, v2, cov2, **kw)
    hbr = params.risk.hbr_m if params.risk.hbr_m is not None else params.scenario.r_eff_m
    r, v, cov = pc_inputs(draft)
    pc = float(pc_foster(r, v, cov[:3, :3], hbr))
    cdm = make_cdm(r1, v1, cov1, r2, v2, cov2, collision_probability=pc,
                   collision_probability_method=PC_METHOD, **kw)
    cdm.comments.append(f"satavoid example: hand-built GEO crossing (docs/examples/"
                        f"make_examples.py), Pc with HBR {hbr:g} m")
    p = HERE / "geo-crossing.kvn"
    p.write_text(write_kvn(cdm), encoding="utf-8")
    return p


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=None, help="params file (default: load_params())")
    params = load_params(ap.parse_args().params)
    for p in [*eval_example(params), crossing_example(params)]:
        print(f"wrote {p}")


if __name__ == "__main__":
    main()
