"""satavoid.risk.cdm: CCSDS 508.0-B-1 CDM writer/reader (KVN and XML).

The writer is checked with an independent, maintained reader (ccsds-ndm-py, MPL-2.0, a
test-only dependency) and our reader with real CDMs written by NASA CARA (two messages from
CARA_Analysis_Tools, tests/data/risk/cdm/, with CARA's published 2-D Pc for them)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from satavoid.risk import pc_foster, rtn_to_inertial
from satavoid.risk.cdm import (
    COV_KEYS,
    CdmError,
    make_cdm,
    pc_inputs,
    read_cdm,
    read_kvn,
    read_xml,
    write_cdm,
    write_kvn,
    write_xml,
)

DATA = Path(__file__).parent / "data" / "risk"
TERRA = DATA / "cdm" / "000025994_conj_000037558_20210324_151047_20210323_154356.cdm"
HST = DATA / "cdm" / "000020580_conj_000022015_20210315_212955_20210313_065123.cdm"
CARA = {
    c["id"]: c for c in json.loads((DATA / "cara_pc_method_conjunctions.json").read_text())["cases"]
}


@pytest.fixture(scope="module")
def ndm():
    return pytest.importorskip("ccsds_ndm", reason="independent CDM reader ccsds-ndm-py")


def _cov6(c3, rng):
    """A PSD 6x6 RTN covariance with the given 3x3 position block."""
    A = rng.normal(size=(3, 3)) * 1e-2
    vel = A @ A.T + np.eye(3) * 1e-6
    L = np.linalg.cholesky(np.asarray(c3))
    cross = L @ (rng.normal(size=(3, 3)) * 1e-4)
    C = np.zeros((6, 6))
    C[:3, :3] = c3
    C[:3, 3:] = cross
    C[3:, :3] = cross.T
    C[3:, 3:] = vel + cross.T @ np.linalg.solve(np.asarray(c3), cross)
    return C


def _message():
    c = CARA["000025994_conj_000037558_20210324_151047_20210323_154356"]
    rng = np.random.default_rng(0)
    C1 = _cov6(c["cov1_rtn_m2"], rng)
    C2 = _cov6(c["cov2_rtn_m2"], rng)
    r, v, C = (
        c["r2_m"] - np.array(c["r1_m"]),
        np.subtract(c["v2_mps"], c["v1_mps"]),
        rtn_to_inertial(C1, c["r1_m"], c["v1_mps"]) + rtn_to_inertial(C2, c["r2_m"], c["v2_mps"]),
    )
    pc = pc_foster(r, v, C, c["hbr_m"])
    cdm = make_cdm(
        c["r1_m"],
        c["v1_mps"],
        C1,
        c["r2_m"],
        c["v2_mps"],
        C2,
        tca=c["tca"],
        creation_date="2021-03-23T15:43:56.000",
        originator="SATAVOID",
        message_id="SATAVOID-TEST-0001",
        message_for="TERRA",
        object1=dict(
            object_designator="25994",
            catalog_name="SATCAT",
            object_name="TERRA",
            international_designator="1999-068A",
            maneuverable="YES",
            extra={
                "OBJECT_TYPE": "PAYLOAD",
                "GRAVITY_MODEL": "EGM-96: 36D 36O",
                "CD_AREA_OVER_MASS": "0.023827",
            },
        ),
        object2=dict(
            object_designator="37558",
            catalog_name="SATCAT",
            object_name="IRIDIUM 33 DEB",
            international_designator="1997-051ZZ",
            covariance_method="DEFAULT",
            maneuverable="NO",
        ),
        collision_probability=pc,
        collision_probability_method="FOSTER-1992",
    )
    cdm.comments.append("written by satavoid tests")
    return cdm, C1, C2, pc, c


def _pc_from_ndm(msg, hbr):
    """Pc recomputed from the independent reader's fields only."""
    segs = msg.body.segments
    sv = [
        np.array(
            [getattr(s.data.state_vector, k) for k in ("x", "y", "z", "x_dot", "y_dot", "z_dot")]
        )
        * 1e3
        for s in segs
    ]
    covs = []
    for s in segs:
        cm = s.data.covariance_matrix
        C = np.zeros((6, 6))
        names = [k.lower() for k in COV_KEYS]
        ij = [(i, j) for i in range(6) for j in range(i + 1)]
        for (i, j), n in zip(ij, names):
            C[i, j] = C[j, i] = getattr(cm, n)
        covs.append(rtn_to_inertial(C, sv[len(covs)][:3], sv[len(covs)][3:]))
    return pc_foster(sv[1][:3] - sv[0][:3], sv[1][3:] - sv[0][3:], covs[0] + covs[1], hbr), sv


@pytest.mark.parametrize("fmt", ["kvn", "xml"])
def test_written_cdm_parsed_by_independent_reader(tmp_path, ndm, fmt):
    cdm, C1, C2, pc, case = _message()
    path = write_cdm(cdm, tmp_path / f"msg.{'xml' if fmt == 'xml' else 'cdm'}")
    msg = ndm.Cdm.from_file(str(path))
    h, rel = msg.header, msg.body.relative_metadata_data
    assert (h.creation_date, h.originator, h.message_id, h.message_for) == (
        "2021-03-23T15:43:56.000",
        "SATAVOID",
        "SATAVOID-TEST-0001",
        "TERRA",
    )
    assert str(msg.version) == "1.0"
    assert rel.tca == case["tca"]
    assert rel.miss_distance == cdm.miss_distance_m
    assert rel.relative_speed == cdm.relative_speed_mps
    assert rel.collision_probability == pc
    assert str(rel.collision_probability_method) == "FOSTER-1992"
    rsv = rel.relative_state_vector
    assert np.array_equal(
        [rsv.relative_position_r, rsv.relative_position_t, rsv.relative_position_n],
        cdm.relative_position_rtn_m,
    )
    assert np.array_equal(
        [rsv.relative_velocity_r, rsv.relative_velocity_t, rsv.relative_velocity_n],
        cdm.relative_velocity_rtn_mps,
    )
    m1, m2 = (s.metadata for s in msg.body.segments)
    assert str(m1.object) == "OBJECT1" and str(m2.object) == "OBJECT2"
    assert (m1.object_designator, m1.catalog_name, m1.object_name, m1.international_designator) == (
        "25994",
        "SATCAT",
        "TERRA",
        "1999-068A",
    )
    assert m2.object_name == "IRIDIUM 33 DEB" and str(m2.covariance_method) == "DEFAULT"
    assert str(m1.maneuverable) == "YES" and str(m2.maneuverable) == "NO"
    assert str(m1.ref_frame) == "EME2000" and str(m1.object_type) == "PAYLOAD"
    assert m1.gravity_model == "EGM-96: 36D 36O"
    assert m1.ephemeris_name == "NONE"
    # Pc recomputed from the independently parsed states and covariances
    pc_ndm, sv = _pc_from_ndm(msg, case["hbr_m"])
    assert np.allclose(sv[0], np.r_[case["r1_m"], case["v1_mps"]], rtol=1e-15, atol=1e-9)
    assert abs(pc_ndm / pc - 1) < 1e-12
    assert abs(pc_ndm / case["pc2d"] - 1) < 1e-3  # and CARA's value for this conjunction
    cm = msg.body.segments[1].data.covariance_matrix
    assert cm.cr_r == C2[0, 0] and cm.cndot_ndot == C2[5, 5] and cm.ctdot_r == C2[4, 0]


def test_round_trip_kvn_and_xml(tmp_path):
    cdm, C1, C2, pc, case = _message()
    for text, reader in ((write_kvn(cdm), read_kvn), (write_xml(cdm), read_xml)):
        back = reader(text)
        assert back.message_id == cdm.message_id and back.tca == cdm.tca
        assert back.miss_distance_m == cdm.miss_distance_m
        assert back.collision_probability == pc
        assert back.comments == ["written by satavoid tests"]
        assert np.array_equal(back.relative_position_rtn_m, cdm.relative_position_rtn_m)
        for a, b in ((back.object1, cdm.object1), (back.object2, cdm.object2)):
            assert np.array_equal(a.cov_rtn, b.cov_rtn)
            assert np.allclose(a.r_m, b.r_m, rtol=1e-15) and np.allclose(
                a.v_mps, b.v_mps, rtol=1e-15
            )
            assert (a.object_name, a.maneuverable, a.covariance_method) == (
                b.object_name,
                b.maneuverable,
                b.covariance_method,
            )
        assert back.object1.extra == {
            "OBJECT_TYPE": "PAYLOAD",
            "GRAVITY_MODEL": "EGM-96: 36D 36O",
            "CD_AREA_OVER_MASS": "0.023827",
        }
        r, v, C = pc_inputs(back)
        assert abs(pc_foster(r, v, C, case["hbr_m"]) / pc - 1) < 1e-12
    p = write_cdm(cdm, tmp_path / "a.xml")
    assert p.read_text().startswith("<?xml") and read_cdm(p).message_id == cdm.message_id


@pytest.mark.parametrize("path", [TERRA, HST], ids=["TERRA", "HST"])
def test_reads_real_cara_cdms_and_recovers_caras_pc(path):
    cdm = read_cdm(path)
    case = CARA[path.stem]
    r, v, C = pc_inputs(cdm)
    pc = pc_foster(r, v, C, case["hbr_m"], miss="norm")
    assert abs(pc / case["pc2d_noadj"] - 1) < 1e-6  # CARA's PcCircle on the same CDM
    assert cdm.originator == "CARA" and cdm.collision_probability_method == "FOSTER-1992"
    assert abs(cdm.collision_probability / pc - 1) < 2e-3  # the CDM's own 4-digit Pc
    assert cdm.object1.extra["OBS_USED"].isdigit() and "SEDR" in cdm.object2.extra
    assert any("HBR" in c for c in cdm.comments)
    assert any("Inclination" in c for c in cdm.object1.comments)


def test_our_reader_agrees_with_independent_reader_on_cara_file(ndm):
    ours = read_cdm(TERRA)
    theirs = ndm.Cdm.from_file(str(TERRA))
    for o, s in zip((ours.object1, ours.object2), theirs.body.segments):
        sv = s.data.state_vector
        assert np.array_equal(o.r_m, np.array([sv.x, sv.y, sv.z]) * 1e3)
        cm = s.data.covariance_matrix
        assert o.cov_rtn[3, 1] == cm.crdot_t and o.cov_rtn[5, 4] == cm.cndot_tdot
        assert o.object_name == s.metadata.object_name
    assert ours.miss_distance_m == theirs.body.relative_metadata_data.miss_distance


# ----------------------------------------------------------------------------- errors
TEXT = TERRA.read_text()


def _line_of(text, key, nth=0):
    hits = [i + 1 for i, ln in enumerate(text.splitlines()) if re.match(rf"\s*{key}\s*=", ln)]
    return hits[nth]


def _edit(text, key, new, nth=0):
    lines = text.splitlines()
    i = _line_of(text, key, nth) - 1
    if new is None:
        del lines[i]
    else:
        lines[i] = new
    return "\n".join(lines) + "\n"


def test_missing_mandatory_keywords():
    with pytest.raises(CdmError, match="missing mandatory keyword MISS_DISTANCE"):
        read_kvn(_edit(TEXT, "MISS_DISTANCE", None))
    with pytest.raises(CdmError, match="missing mandatory keyword MESSAGE_ID in header"):
        read_kvn(_edit(TEXT, "MESSAGE_ID", None))
    with pytest.raises(CdmError, match="missing mandatory keyword REF_FRAME in object 2"):
        read_kvn(_edit(TEXT, "REF_FRAME", None, nth=1))
    with pytest.raises(CdmError, match="missing mandatory keyword CTDOT_N in object 1"):
        read_kvn(_edit(TEXT, "CTDOT_N", None))


def test_unknown_unit_names_keyword_and_line():
    n = _line_of(TEXT, "MISS_DISTANCE")
    with pytest.raises(CdmError, match=rf"line {n}: unknown unit \[km\] for MISS_DISTANCE"):
        read_kvn(_edit(TEXT, "MISS_DISTANCE", "MISS_DISTANCE = 0.108 [km]"))
    n = _line_of(TEXT, "CT_T", 1)
    with pytest.raises(CdmError, match=rf"line {n}: unknown unit \[km\*\*2\] for CT_T"):
        read_kvn(_edit(TEXT, "CT_T", "CT_T = 1.0 [km**2]", nth=1))


def test_malformed_numbers_name_keyword_and_line():
    n = _line_of(TEXT, "Y_DOT")
    with pytest.raises(CdmError, match=rf"line {n}: Y_DOT value '7.1.2' is not a number"):
        read_kvn(_edit(TEXT, "Y_DOT", "Y_DOT = 7.1.2 [km/s]"))
    n = _line_of(TEXT, "CR_R", 1)
    with pytest.raises(CdmError, match=rf"line {n}: CR_R value 'NaN' is not a finite number"):
        read_kvn(_edit(TEXT, "CR_R", "CR_R = NaN [m**2]", nth=1))
    n = _line_of(TEXT, "OBS_USED")
    with pytest.raises(CdmError, match=rf"line {n}: OBS_USED value '4.5' is not an integer"):
        read_kvn(_edit(TEXT, "OBS_USED", "OBS_USED = 4.5"))
    n = _line_of(TEXT, "TCA")
    with pytest.raises(CdmError, match=rf"line {n}: TCA value .* is not a CCSDS epoch"):
        read_kvn(_edit(TEXT, "TCA", "TCA = 24 March 2021"))


def test_non_psd_covariance_names_object_and_lines():
    first = _line_of(TEXT, "CR_R", 1)
    last = _line_of(TEXT, "CNDOT_NDOT", 1)
    bad = _edit(TEXT, "CN_N", "CN_N = -5.0 [m**2]", nth=1)
    with pytest.raises(
        CdmError,
        match=rf"OBJECT2 .*lines {first}-{last}\) is not positive "
        r"semi-definite",
    ):
        read_kvn(bad)


def test_structural_errors():
    n = _line_of(TEXT, "MISS_DISTANCE")
    dup = TEXT.replace("MISS_DISTANCE", "MISS_DISTANCE = 1 [m]\nMISS_DISTANCE", 1)
    with pytest.raises(CdmError, match=rf"line {n + 1}: duplicate keyword MISS_DISTANCE"):
        read_kvn(dup)
    with pytest.raises(CdmError, match="unknown keyword FOO_BAR"):
        read_kvn(TEXT.replace("SEDR", "FOO_BAR", 1))
    with pytest.raises(CdmError, match="expected OBJECT1"):
        read_kvn(_edit(TEXT, "OBJECT", "OBJECT = OBJECT2"))
    with pytest.raises(CdmError, match="not a 'KEYWORD = value' line"):
        read_kvn(TEXT.replace("ORIGINATOR ", "ORIGINATOR: ", 1).replace("= CARA", "CARA", 1))


def test_xml_errors_name_element_line(tmp_path):
    cdm, *_ = _message()
    xml = write_xml(cdm)
    lines = xml.splitlines()
    n = next(i + 1 for i, ln in enumerate(lines) if "<RELATIVE_SPEED" in ln)
    bad = xml.replace('<RELATIVE_SPEED units="m/s">', '<RELATIVE_SPEED units="km/s">')
    with pytest.raises(CdmError, match=rf"line {n}: unknown unit \[km/s\] for RELATIVE_SPEED"):
        read_xml(bad)
    no_tca = re.sub(r"\s*<TCA>.*</TCA>", "", xml)
    with pytest.raises(CdmError, match="missing mandatory keyword TCA"):
        read_xml(no_tca)
    with pytest.raises(CdmError, match="malformed XML"):
        read_xml(xml.replace("</header>", ""))
    p = tmp_path / "bad.xml"
    p.write_text(bad)
    with pytest.raises(CdmError, match=r"bad\.xml: line"):
        read_cdm(p)


def test_non_inertial_frame_and_non_finite_write_are_errors():
    cdm, *_ = _message()
    cdm.object2.ref_frame = "ITRF"
    with pytest.raises(CdmError, match="OBJECT2 REF_FRAME 'ITRF' is not inertial"):
        pc_inputs(cdm)
    cdm.miss_distance_m = float("nan")
    with pytest.raises(CdmError, match="non-finite"):
        write_kvn(cdm)
