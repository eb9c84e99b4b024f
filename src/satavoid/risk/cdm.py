"""CCSDS Conjunction Data Message (CDM, CCSDS 508.0-B-1) writer and reader, KVN and XML.

The message is a small dataclass (`Cdm` with two `CdmObject`s) in SI units: states in m and
m/s (written in the standard's km and km/s), covariances as 6x6 RTN matrices in m^2, m^2/s,
m^2/s^2 (the 21 lower-triangle keywords CR_R .. CNDOT_NDOT). Optional keywords the
dataclass has no field for are kept in order in `extra` (per section) and written back.

The reader raises `CdmError` naming the keyword and the line number for a missing mandatory
keyword, a unit other than the standard's, a malformed number (NaN and inf included) or
epoch, a duplicated keyword, and a covariance that is not positive semi-definite (naming
the object and the lines of its covariance block). Only the 6x6 position-velocity block is
interpreted; the optional drag / SRP / thrust rows (CDRG_*, CSRP_*, CTHR_*) are kept in
`extra` with their units checked.

Conventions: RELATIVE_POSITION/VELOCITY_R/T/N are object 2 minus object 1 in object 1's RTN
frame (`satavoid.astro.dynamics.rtn_basis`), the velocity difference rotated without the
frame's rotation term, as the covariance rotation (`covariance.rtn_to_inertial`).
"""

from __future__ import annotations

import math
import re
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from satavoid.astro.dynamics import rtn_basis
from satavoid.risk.covariance import covariance_problems, rtn_to_inertial

CDM_VERSION = "1.0"


class CdmError(ValueError):
    """A CDM that cannot be read or written (the message names the keyword and line)."""


# ----------------------------------------------------------------------------- keywords
HEADER_KEYS = ["CCSDS_CDM_VERS", "CREATION_DATE", "ORIGINATOR", "MESSAGE_FOR", "MESSAGE_ID"]
HEADER_MANDATORY = {"CCSDS_CDM_VERS", "CREATION_DATE", "ORIGINATOR", "MESSAGE_ID"}

REL_KEYS = [
    "TCA",
    "MISS_DISTANCE",
    "RELATIVE_SPEED",
    "RELATIVE_POSITION_R",
    "RELATIVE_POSITION_T",
    "RELATIVE_POSITION_N",
    "RELATIVE_VELOCITY_R",
    "RELATIVE_VELOCITY_T",
    "RELATIVE_VELOCITY_N",
    "START_SCREEN_PERIOD",
    "STOP_SCREEN_PERIOD",
    "SCREEN_VOLUME_FRAME",
    "SCREEN_VOLUME_SHAPE",
    "SCREEN_VOLUME_X",
    "SCREEN_VOLUME_Y",
    "SCREEN_VOLUME_Z",
    "SCREEN_ENTRY_TIME",
    "SCREEN_EXIT_TIME",
    "COLLISION_PROBABILITY",
    "COLLISION_PROBABILITY_METHOD",
]
REL_MANDATORY = {"TCA", "MISS_DISTANCE"}
REL_STATE_KEYS = REL_KEYS[3:9]  # inside <relativeStateVector> in XML

META_KEYS = [
    "OBJECT",
    "OBJECT_DESIGNATOR",
    "CATALOG_NAME",
    "OBJECT_NAME",
    "INTERNATIONAL_DESIGNATOR",
    "OBJECT_TYPE",
    "OPERATOR_CONTACT_POSITION",
    "OPERATOR_ORGANIZATION",
    "OPERATOR_PHONE",
    "OPERATOR_EMAIL",
    "EPHEMERIS_NAME",
    "COVARIANCE_METHOD",
    "MANEUVERABLE",
    "ORBIT_CENTER",
    "REF_FRAME",
    "GRAVITY_MODEL",
    "ATMOSPHERIC_MODEL",
    "N_BODY_PERTURBATIONS",
    "SOLAR_RAD_PRESSURE",
    "EARTH_TIDES",
    "INTRACK_THRUST",
]
META_MANDATORY = {
    "OBJECT",
    "OBJECT_DESIGNATOR",
    "CATALOG_NAME",
    "OBJECT_NAME",
    "INTERNATIONAL_DESIGNATOR",
    "EPHEMERIS_NAME",
    "COVARIANCE_METHOD",
    "MANEUVERABLE",
    "REF_FRAME",
}
OD_KEYS = [
    "TIME_LASTOB_START",
    "TIME_LASTOB_END",
    "RECOMMENDED_OD_SPAN",
    "ACTUAL_OD_SPAN",
    "OBS_AVAILABLE",
    "OBS_USED",
    "TRACKS_AVAILABLE",
    "TRACKS_USED",
    "RESIDUALS_ACCEPTED",
    "WEIGHTED_RMS",
]
ADD_KEYS = [
    "AREA_PC",
    "AREA_DRG",
    "AREA_SRP",
    "MASS",
    "CD_AREA_OVER_MASS",
    "CR_AREA_OVER_MASS",
    "THRUST_ACCELERATION",
    "SEDR",
]
STATE_KEYS = ["X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT"]
_AX = ["R", "T", "N", "RDOT", "TDOT", "NDOT"]
COV_KEYS = [f"C{_AX[i]}_{_AX[j]}" for i in range(6) for j in range(i + 1)]  # CR_R .. CNDOT_NDOT
COV_EXTRA_KEYS = (
    [f"CDRG_{a}" for a in _AX]
    + ["CDRG_DRG"]
    + [f"CSRP_{a}" for a in _AX]
    + ["CSRP_DRG", "CSRP_SRP"]
    + [f"CTHR_{a}" for a in _AX]
    + ["CTHR_DRG", "CTHR_SRP", "CTHR_THR"]
)
DATA_KEYS = OD_KEYS + ADD_KEYS + STATE_KEYS + COV_KEYS + COV_EXTRA_KEYS

EPOCH_KEYS = {
    "CREATION_DATE",
    "TCA",
    "START_SCREEN_PERIOD",
    "STOP_SCREEN_PERIOD",
    "SCREEN_ENTRY_TIME",
    "SCREEN_EXIT_TIME",
    "TIME_LASTOB_START",
    "TIME_LASTOB_END",
}
INT_KEYS = {"OBS_AVAILABLE", "OBS_USED", "TRACKS_AVAILABLE", "TRACKS_USED"}
TEXT_KEYS = (
    (set(HEADER_KEYS) - {"CREATION_DATE"})
    | {"COLLISION_PROBABILITY_METHOD", "SCREEN_VOLUME_FRAME", "SCREEN_VOLUME_SHAPE"}
    | set(META_KEYS)
)


def _cov_unit(key: str) -> str:
    a, b = key[1:].split("_", 1)
    nd = a.endswith("DOT") + b.endswith("DOT")
    return ["m**2", "m**2/s", "m**2/s**2"][nd]


UNITS: dict[str, str] = {
    "MISS_DISTANCE": "m",
    "RELATIVE_SPEED": "m/s",
    **{k: "m" for k in REL_KEYS[3:6]},
    **{k: "m/s" for k in REL_KEYS[6:9]},
    "SCREEN_VOLUME_X": "m",
    "SCREEN_VOLUME_Y": "m",
    "SCREEN_VOLUME_Z": "m",
    "RECOMMENDED_OD_SPAN": "d",
    "ACTUAL_OD_SPAN": "d",
    "RESIDUALS_ACCEPTED": "%",
    "AREA_PC": "m**2",
    "AREA_DRG": "m**2",
    "AREA_SRP": "m**2",
    "MASS": "kg",
    "CD_AREA_OVER_MASS": "m**2/kg",
    "CR_AREA_OVER_MASS": "m**2/kg",
    "THRUST_ACCELERATION": "m/s**2",
    "SEDR": "W/kg",
    "X": "km",
    "Y": "km",
    "Z": "km",
    "X_DOT": "km/s",
    "Y_DOT": "km/s",
    "Z_DOT": "km/s",
    **{k: _cov_unit(k) for k in COV_KEYS},
}
for _k in COV_EXTRA_KEYS:
    _a, _b = _k.split("_", 1)
    _dot = _b.endswith("DOT")
    if _b in ("DRG", "SRP", "THR"):
        UNITS[_k] = {
            ("CDRG", "DRG"): "m**4/kg**2",
            ("CSRP", "DRG"): "m**4/kg**2",
            ("CSRP", "SRP"): "m**4/kg**2",
            ("CTHR", "DRG"): "m**2/s**2/kg",
            ("CTHR", "SRP"): "m**2/s**2/kg",
            ("CTHR", "THR"): "m**2/s**4",
        }[(_a, _b)]
    elif _a == "CTHR":
        UNITS[_k] = "m**2/s**3" if _dot else "m**2/s**2"
    else:
        UNITS[_k] = "m**3/(kg*s)" if _dot else "m**3/kg"
NUMERIC_KEYS = set(UNITS) | {"COLLISION_PROBABILITY", "WEIGHTED_RMS"} | INT_KEYS
ALLOWED_UNITLESS = {"COLLISION_PROBABILITY", "WEIGHTED_RMS"} | INT_KEYS

_HEADER_ALLOWED = frozenset(HEADER_KEYS)
_REL_ALLOWED = frozenset(REL_KEYS)
_OBJ_ALLOWED = frozenset(META_KEYS + DATA_KEYS)
_EPOCH_RE = re.compile(r"^\d{4}-(\d{2}-\d{2}|\d{3})T\d{2}:\d{2}:\d{2}(\.\d+)?Z?$")
_KVN_RE = re.compile(r"^\s*([A-Z0-9_]+)\s*=\s*(.*?)\s*$")
_UNIT_RE = re.compile(r"^(.*?)\s*\[([^\]]*)\]$")


# ----------------------------------------------------------------------------- dataclasses
@dataclass
class CdmObject:
    """One object of a CDM (OBJECT1 or OBJECT2): metadata, state (SI) and RTN covariance."""

    object: str  # "OBJECT1" or "OBJECT2"
    object_designator: str
    catalog_name: str
    object_name: str
    international_designator: str
    ephemeris_name: str
    covariance_method: str  # "CALCULATED" or "DEFAULT"
    maneuverable: str  # "YES", "NO" or "N/A"
    ref_frame: str  # "EME2000", "GCRF" or "ITRF"
    r_m: np.ndarray  # (3,) position, m
    v_mps: np.ndarray  # (3,) velocity, m/s
    cov_rtn: np.ndarray  # (6, 6) RTN covariance, m^2, m^2/s, m^2/s^2
    extra: dict[str, str] = field(default_factory=dict)  # other keywords, value text
    comments: list[str] = field(default_factory=list)


@dataclass
class Cdm:
    """A CCSDS 508.0-B-1 conjunction data message (SI units; see the module docstring)."""

    creation_date: str
    originator: str
    message_id: str
    tca: str
    miss_distance_m: float
    object1: CdmObject
    object2: CdmObject
    relative_speed_mps: float | None = None
    relative_position_rtn_m: np.ndarray | None = None  # (3,) in object1's RTN
    relative_velocity_rtn_mps: np.ndarray | None = None
    collision_probability: float | None = None
    collision_probability_method: str | None = None
    message_for: str | None = None
    version: str = CDM_VERSION
    extra: dict[str, str] = field(default_factory=dict)  # other relative metadata/data
    comments: list[str] = field(default_factory=list)


INERTIAL_FRAMES = ("EME2000", "GCRF", "ICRF")


def make_cdm(
    r1_m,
    v1_mps,
    cov1_rtn,
    r2_m,
    v2_mps,
    cov2_rtn,
    *,
    tca: str,
    creation_date: str,
    originator: str,
    message_id: str,
    object1: dict,
    object2: dict,
    collision_probability: float | None = None,
    collision_probability_method: str | None = None,
    ref_frame: str = "EME2000",
    **kw,
) -> Cdm:
    """Build a Cdm from inertial states and RTN covariances, computing MISS_DISTANCE,
    RELATIVE_SPEED and the relative position / velocity in object 1's RTN frame.
    object1 / object2: dicts of the metadata fields (object_designator, catalog_name,
    object_name, international_designator, and optionally ephemeris_name ("NONE"),
    covariance_method ("CALCULATED"), maneuverable ("N/A"), extra)."""
    r1, v1, r2, v2 = (np.asarray(x, float).reshape(3) for x in (r1_m, v1_mps, r2_m, v2_mps))
    B = rtn_basis(r1, v1)
    dr = r2 - r1
    dv = v2 - v1
    objs = []
    for name, (r, v, c, meta) in (
        ("OBJECT1", (r1, v1, cov1_rtn, object1)),
        ("OBJECT2", (r2, v2, cov2_rtn, object2)),
    ):
        m = {
            "ephemeris_name": "NONE",
            "covariance_method": "CALCULATED",
            "maneuverable": "N/A",
            "ref_frame": ref_frame,
            **meta,
        }
        objs.append(
            CdmObject(object=name, r_m=r, v_mps=v, cov_rtn=np.array(c, float).reshape(6, 6), **m)
        )
    return Cdm(
        creation_date=creation_date,
        originator=originator,
        message_id=message_id,
        tca=tca,
        miss_distance_m=float(np.linalg.norm(dr)),
        relative_speed_mps=float(np.linalg.norm(dv)),
        relative_position_rtn_m=B @ dr,
        relative_velocity_rtn_mps=B @ dv,
        collision_probability=collision_probability,
        collision_probability_method=collision_probability_method,
        object1=objs[0],
        object2=objs[1],
        **kw,
    )


def pc_inputs(cdm: Cdm):
    """(r_rel_m, v_rel_mps, cov_rel) for the Pc functions: object 2 minus object 1 in the
    states' inertial frame, and the combined 6x6 covariance rotated from both RTN frames.
    Raises CdmError for a non-inertial REF_FRAME (e.g. ITRF: convert the states first)."""
    for o in (cdm.object1, cdm.object2):
        if o.ref_frame.upper() not in INERTIAL_FRAMES:
            raise CdmError(
                f"{o.object} REF_FRAME {o.ref_frame!r} is not inertial "
                f"({', '.join(INERTIAL_FRAMES)}): convert the state first"
            )
    c1 = rtn_to_inertial(cdm.object1.cov_rtn, cdm.object1.r_m, cdm.object1.v_mps)
    c2 = rtn_to_inertial(cdm.object2.cov_rtn, cdm.object2.r_m, cdm.object2.v_mps)
    return (cdm.object2.r_m - cdm.object1.r_m, cdm.object2.v_mps - cdm.object1.v_mps, c1 + c2)


# ----------------------------------------------------------------------------- formatting
def _num(x: float) -> str:
    if not np.isfinite(x):
        raise CdmError(f"cannot write a non-finite number ({x})")
    return repr(float(x))


def _cov_items(cov: np.ndarray) -> list[tuple[str, float]]:
    c = np.asarray(cov, float)
    if c.shape != (6, 6):
        raise CdmError(f"cov_rtn must be 6x6, got {c.shape}")
    out = []
    for i in range(6):
        for j in range(i + 1):
            out.append((f"C{_AX[i]}_{_AX[j]}", float(c[i, j])))
    return out


def _sections(cdm: Cdm):
    """The message as ordered sections of (key, value text, unit or None)."""
    head = [
        ("CCSDS_CDM_VERS", cdm.version, None),
        ("CREATION_DATE", cdm.creation_date, None),
        ("ORIGINATOR", cdm.originator, None),
    ]
    if cdm.message_for is not None:
        head.append(("MESSAGE_FOR", cdm.message_for, None))
    head.append(("MESSAGE_ID", cdm.message_id, None))
    rel = [("TCA", cdm.tca, None), ("MISS_DISTANCE", _num(cdm.miss_distance_m), "m")]
    if cdm.relative_speed_mps is not None:
        rel.append(("RELATIVE_SPEED", _num(cdm.relative_speed_mps), "m/s"))
    if cdm.relative_position_rtn_m is not None:
        rel += [(k, _num(x), "m") for k, x in zip(REL_KEYS[3:6], cdm.relative_position_rtn_m)]
    if cdm.relative_velocity_rtn_mps is not None:
        rel += [(k, _num(x), "m/s") for k, x in zip(REL_KEYS[6:9], cdm.relative_velocity_rtn_mps)]
    extra_rel = dict(cdm.extra)
    for k in REL_KEYS[9:19]:
        if k in extra_rel:
            rel.append((k, extra_rel.pop(k), UNITS.get(k)))
    if cdm.collision_probability is not None:
        rel.append(("COLLISION_PROBABILITY", _num(cdm.collision_probability), None))
    if cdm.collision_probability_method is not None:
        rel.append(("COLLISION_PROBABILITY_METHOD", cdm.collision_probability_method, None))
    rel += [(k, v, UNITS.get(k)) for k, v in extra_rel.items()]
    objs = []
    for o in (cdm.object1, cdm.object2):
        ex = dict(o.extra)
        meta = []
        for k in META_KEYS:
            attr = k.lower()
            if hasattr(o, attr) and attr not in ("extra", "comments"):
                meta.append((k, str(getattr(o, attr)), None))
            elif k in ex:
                meta.append((k, ex.pop(k), None))
        data = [(k, ex.pop(k), UNITS.get(k)) for k in OD_KEYS + ADD_KEYS if k in ex]
        sv = list(np.asarray(o.r_m, float) / 1e3) + list(np.asarray(o.v_mps, float) / 1e3)
        data += [(k, _num(x), UNITS[k]) for k, x in zip(STATE_KEYS, sv)]
        data += [(k, _num(x), UNITS[k]) for k, x in _cov_items(o.cov_rtn)]
        data += [(k, ex.pop(k), UNITS.get(k)) for k in COV_EXTRA_KEYS if k in ex]
        if ex:
            raise CdmError(f"{o.object}: unknown extra keywords {sorted(ex)}")
        objs.append((o, meta, data))
    return head, rel, objs


def write_kvn(cdm: Cdm) -> str:
    """The message as KVN text (one 'KEYWORD = value [unit]' per line)."""
    head, rel, objs = _sections(cdm)
    lines: list[str] = []

    def put(items):
        for k, v, u in items:
            lines.append(f"{k:<36} = {v}" + (f" [{u}]" if u else ""))

    put(head[:1])
    lines += [f"COMMENT {c}" for c in cdm.comments]
    put(head[1:])
    put(rel)
    for o, meta, data in objs:
        lines += [f"COMMENT {c}" for c in o.comments]
        put(meta)
        put(data)
    return "\n".join(lines) + "\n"


def write_xml(cdm: Cdm) -> str:
    """The message in the CCSDS NDM/XML CDM layout (<cdm><header/><body>
    <relativeMetadataData/><segment><metadata/><data/></segment> x 2</body></cdm>)."""
    head, rel, objs = _sections(cdm)

    def el(k, v, u, ind):
        attr = f' units="{escape(u)}"' if u else ""
        return f"{ind}<{k}{attr}>{escape(v)}</{k}>"

    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<cdm id="CCSDS_CDM_VERS" version="{escape(cdm.version)}">',
        "  <header>",
    ]
    out += [f"    <COMMENT>{escape(c)}</COMMENT>" for c in cdm.comments]
    out += [el(k, v, u, "    ") for k, v, u in head[1:]]
    out += ["  </header>", "  <body>", "    <relativeMetadataData>"]
    in_sv = False
    for k, v, u in rel:
        if k in REL_STATE_KEYS and not in_sv:
            out.append("      <relativeStateVector>")
            in_sv = True
        if k not in REL_STATE_KEYS and in_sv:
            out.append("      </relativeStateVector>")
            in_sv = False
        out.append(el(k, v, u, "        " if in_sv else "      "))
    if in_sv:
        out.append("      </relativeStateVector>")
    out.append("    </relativeMetadataData>")
    groups = (
        ("odParameters", OD_KEYS),
        ("additionalParameters", ADD_KEYS),
        ("stateVector", STATE_KEYS),
        ("covarianceMatrix", COV_KEYS + COV_EXTRA_KEYS),
    )
    for o, meta, data in objs:
        out += ["    <segment>", "      <metadata>"]
        out += [f"        <COMMENT>{escape(c)}</COMMENT>" for c in o.comments]
        out += [el(k, v, u, "        ") for k, v, u in meta]
        out += ["      </metadata>", "      <data>"]
        dd = {k: (v, u) for k, v, u in data}
        for tag, keys in groups:
            items = [(k, *dd[k]) for k in keys if k in dd]
            if items:
                out.append(f"        <{tag}>")
                out += [el(k, v, u, "          ") for k, v, u in items]
                out.append(f"        </{tag}>")
        out += ["      </data>", "    </segment>"]
    out += ["  </body>", "</cdm>"]
    return "\n".join(out) + "\n"


def write_cdm(cdm: Cdm, path, fmt: str | None = None) -> Path:
    """Write to `path` as KVN or XML (fmt 'kvn'/'xml', default from the suffix: .xml -> XML)."""
    p = Path(path)
    fmt = fmt or ("xml" if p.suffix.lower() == ".xml" else "kvn")
    if fmt not in ("kvn", "xml"):
        raise CdmError(f"format must be 'kvn' or 'xml', got {fmt!r}")
    p.write_text(write_xml(cdm) if fmt == "xml" else write_kvn(cdm), encoding="utf-8")
    return p


# ----------------------------------------------------------------------------- reading
@dataclass
class _Item:
    key: str
    value: str
    unit: str | None
    line: int


def _kvn_sections(text: str):
    """Split KVN into (header, relative, [obj1, obj2]) lists of _Item (+ comments)."""
    sections = {"header": [], "rel": [], "obj": []}
    comments = {"header": [], "obj": []}
    part = "header"
    cur: list | None = None
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("COMMENT"):
            txt = line[7:].strip()
            if part == "obj" and cur is not None:
                cur[1].append(txt)
            else:
                comments["header"].append(txt)
            continue
        m = _KVN_RE.match(line)
        if not m:
            raise CdmError(f"line {n}: not a 'KEYWORD = value' line: {raw!r}")
        key, rest = m.group(1), m.group(2)
        um = _UNIT_RE.match(rest)
        value, unit = (um.group(1).strip(), um.group(2).strip()) if um else (rest, None)
        item = _Item(key, value, unit, n)
        if key == "OBJECT":
            part = "obj"
            cur = ([item], [])
            sections["obj"].append(cur)
            continue
        if part == "header" and key not in HEADER_KEYS:
            part = "rel"
        if part == "obj":
            cur[0].append(item)
        else:
            sections[part].append(item)
    return sections, comments


class _Node:
    __slots__ = ("tag", "attrs", "text", "line", "children")

    def __init__(self, tag, attrs, line):
        self.tag, self.attrs, self.line = tag, attrs, line
        self.text = ""
        self.children: list[_Node] = []


def _xml_tree(text: str) -> _Node:
    p = xml.parsers.expat.ParserCreate()
    root = _Node("#root", {}, 0)
    stack = [root]

    def start(tag, attrs):
        node = _Node(tag.split(":")[-1], attrs, p.CurrentLineNumber)
        stack[-1].children.append(node)
        stack.append(node)

    def end(tag):
        stack.pop()

    def chars(data):
        stack[-1].text += data

    p.StartElementHandler = start
    p.EndElementHandler = end
    p.CharacterDataHandler = chars
    try:
        p.Parse(text.encode("utf-8") if isinstance(text, str) else text, True)
    except xml.parsers.expat.ExpatError as exc:
        raise CdmError(f"line {exc.lineno}: malformed XML: {exc}") from exc
    if len(root.children) != 1 or root.children[0].tag != "cdm":
        raise CdmError("XML root element must be <cdm>")
    return root.children[0]


def _flatten(node: _Node, comments: list[str]) -> list[_Item]:
    out = []
    for ch in node.children:
        if ch.tag == "COMMENT":
            comments.append(ch.text.strip())
        elif ch.children:
            out += _flatten(ch, comments)
        else:
            out.append(_Item(ch.tag, ch.text.strip(), ch.attrs.get("units"), ch.line))
    return out


def _xml_sections(text: str):
    root = _xml_tree(text)
    sections = {"header": [], "rel": [], "obj": []}
    comments = {"header": [], "obj": []}
    ver = root.attrs.get("version")
    sections["header"].append(
        _Item("CCSDS_CDM_VERS", ver if ver is not None else "", None, root.line)
    )
    if ver is None:
        sections["header"].pop()
    for ch in root.children:
        if ch.tag == "header":
            sections["header"] += _flatten(ch, comments["header"])
        elif ch.tag == "body":
            for b in ch.children:
                if b.tag == "relativeMetadataData":
                    sections["rel"] += _flatten(b, comments["header"])
                elif b.tag == "segment":
                    cm: list[str] = []
                    sections["obj"].append((_flatten(b, cm), cm))
    return sections, comments


def _float(it: _Item) -> float:
    try:
        x = float(it.value)
    except ValueError:
        raise CdmError(f"line {it.line}: {it.key} value {it.value!r} is not a number") from None
    if not math.isfinite(x):
        raise CdmError(f"line {it.line}: {it.key} value {it.value!r} is not a finite number")
    return x


def _check_item(it: _Item) -> None:
    want = UNITS.get(it.key)
    if it.unit is not None:
        if want is None:
            raise CdmError(f"line {it.line}: {it.key} takes no unit, got [{it.unit}]")
        if it.unit.replace(" ", "").lower() != want.lower():
            raise CdmError(
                f"line {it.line}: unknown unit [{it.unit}] for {it.key} (expected [{want}])"
            )
    if it.key in EPOCH_KEYS and not _EPOCH_RE.match(it.value):
        raise CdmError(
            f"line {it.line}: {it.key} value {it.value!r} is not a CCSDS epoch "
            "(YYYY-MM-DDThh:mm:ss[.d] or YYYY-DDDThh:mm:ss[.d])"
        )
    if it.key in INT_KEYS:
        if not re.fullmatch(r"[+-]?\d+", it.value):
            raise CdmError(f"line {it.line}: {it.key} value {it.value!r} is not an integer")
    elif it.key in NUMERIC_KEYS:
        _float(it)


def _index(items: list[_Item], where: str, mandatory: set[str], end_line: int, allowed) -> dict:
    d: dict[str, _Item] = {}
    for it in items:
        if it.key not in allowed:
            raise CdmError(f"line {it.line}: unknown keyword {it.key} in {where}")
        if it.key in d:
            raise CdmError(
                f"line {it.line}: duplicate keyword {it.key} in {where} (first at "
                f"line {d[it.key].line})"
            )
        _check_item(it)
        d[it.key] = it
    missing = [k for k in sorted(mandatory) if k not in d]
    if missing:
        last = items[-1].line if items else end_line
        raise CdmError(
            f"missing mandatory keyword {missing[0]} in {where} (section ends at line {last})"
        )
    return d


def _object(items, comments, idx: int, end_line: int) -> CdmObject:
    where = f"object {idx + 1} section"
    first = items[0].line if items else end_line
    d = _index(
        items, where, META_MANDATORY | set(STATE_KEYS) | set(COV_KEYS), end_line, _OBJ_ALLOWED
    )
    name = d["OBJECT"].value
    if name != f"OBJECT{idx + 1}":
        raise CdmError(f"line {d['OBJECT'].line}: OBJECT = {name!r}, expected OBJECT{idx + 1}")
    sv = np.array([_float(d[k]) for k in STATE_KEYS]) * 1e3
    cov = np.zeros((6, 6))
    for i in range(6):
        for j in range(i + 1):
            cov[i, j] = cov[j, i] = _float(d[f"C{_AX[i]}_{_AX[j]}"])
    probs = covariance_problems(cov)
    if probs["not_psd"][0]:
        lines = sorted(d[k].line for k in COV_KEYS)
        w = np.linalg.eigvalsh(cov)
        raise CdmError(
            f"{name} (section from line {first}): covariance CR_R .. CNDOT_NDOT "
            f"(lines {lines[0]}-{lines[-1]}) is not positive semi-definite "
            f"(smallest eigenvalue {w[0]:.6g})"
        )
    known = set(META_KEYS) & {f.upper() for f in CdmObject.__dataclass_fields__}
    extra = {
        k: it.value
        for k, it in d.items()
        if k not in known and k not in STATE_KEYS and k not in COV_KEYS
    }
    return CdmObject(
        object=name,
        object_designator=d["OBJECT_DESIGNATOR"].value,
        catalog_name=d["CATALOG_NAME"].value,
        object_name=d["OBJECT_NAME"].value,
        international_designator=d["INTERNATIONAL_DESIGNATOR"].value,
        ephemeris_name=d["EPHEMERIS_NAME"].value,
        covariance_method=d["COVARIANCE_METHOD"].value,
        maneuverable=d["MANEUVERABLE"].value,
        ref_frame=d["REF_FRAME"].value,
        r_m=sv[:3],
        v_mps=sv[3:],
        cov_rtn=cov,
        extra=extra,
        comments=list(comments),
    )


def _build(sections, comments, end_line: int) -> Cdm:
    h = _index(sections["header"], "header", HEADER_MANDATORY, end_line, _HEADER_ALLOWED)
    if h["CCSDS_CDM_VERS"].value not in ("1.0",):
        it = h["CCSDS_CDM_VERS"]
        raise CdmError(f"line {it.line}: CCSDS_CDM_VERS {it.value!r} not supported (1.0)")
    r = _index(sections["rel"], "relative metadata/data", REL_MANDATORY, end_line, _REL_ALLOWED)
    objs = sections["obj"]
    if len(objs) != 2:
        raise CdmError(
            f"expected 2 object sections (OBJECT = OBJECT1, OBJECT2), found "
            f"{len(objs)}" + ("" if objs else ": missing mandatory keyword OBJECT")
        )
    o1 = _object(*objs[0], 0, end_line)
    o2 = _object(*objs[1], 1, end_line)

    def opt(key):
        return _float(r[key]) if key in r else None

    def vec(keys):
        if all(k in r for k in keys):
            return np.array([_float(r[k]) for k in keys])
        if any(k in r for k in keys):
            have = next(r[k] for k in keys if k in r)
            miss = next(k for k in keys if k not in r)
            raise CdmError(f"line {have.line}: {have.key} given without {miss}")
        return None

    done = {
        "TCA",
        "MISS_DISTANCE",
        "RELATIVE_SPEED",
        "COLLISION_PROBABILITY",
        "COLLISION_PROBABILITY_METHOD",
        *REL_KEYS[3:9],
    }
    return Cdm(
        creation_date=h["CREATION_DATE"].value,
        originator=h["ORIGINATOR"].value,
        message_id=h["MESSAGE_ID"].value,
        message_for=h["MESSAGE_FOR"].value if "MESSAGE_FOR" in h else None,
        version=h["CCSDS_CDM_VERS"].value,
        tca=r["TCA"].value,
        miss_distance_m=_float(r["MISS_DISTANCE"]),
        relative_speed_mps=opt("RELATIVE_SPEED"),
        relative_position_rtn_m=vec(REL_KEYS[3:6]),
        relative_velocity_rtn_mps=vec(REL_KEYS[6:9]),
        collision_probability=opt("COLLISION_PROBABILITY"),
        collision_probability_method=(
            r["COLLISION_PROBABILITY_METHOD"].value if "COLLISION_PROBABILITY_METHOD" in r else None
        ),
        object1=o1,
        object2=o2,
        extra={k: it.value for k, it in r.items() if k not in done},
        comments=list(comments["header"]),
    )


def read_kvn(text: str) -> Cdm:
    """Parse KVN text (see the module docstring for the errors raised)."""
    sections, comments = _kvn_sections(text)
    return _build(sections, comments, text.count("\n") + 1)


def read_xml(text: str) -> Cdm:
    """Parse CDM XML text (line numbers in errors are those of the XML elements)."""
    sections, comments = _xml_sections(text)
    return _build(sections, comments, text.count("\n") + 1)


def read_cdm(path) -> Cdm:
    """Read a CDM file, KVN or XML (detected from the first non-blank character '<')."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise CdmError(f"{p}: cannot read: {exc}") from exc
    try:
        return read_xml(text) if text.lstrip().startswith("<") else read_kvn(text)
    except CdmError as exc:
        raise CdmError(f"{p}: {exc}") from None
