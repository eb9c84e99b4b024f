"""Two-line element sets: strict parsing, SGP4 propagation to GCRS, GEO-regime classifier.

Parsing accepts 3-line (name + line 1 + line 2, the CelesTrak ``FORMAT=tle`` layout; a
leading ``"0 "`` on the name line, as in the 3LE format, is dropped) and bare 2-line
element sets, mixed freely. Every record is validated before it is kept:

- line numbers and order (a name, then ``1 ...``, then ``2 ...``);
- a name line must look like a name (see :func:`name_line_problem`); any other line that is
  not an element line is rejected as garbage and never becomes the name of the next set;
- line length (69 columns after trailing whitespace is removed);
- the mod-10 checksum of both lines (digits count their value, ``-`` counts 1);
- the catalog number is the same on both lines;
- the numeric fields parse and are in range: eccentricity in [0, 1), inclination
  0..180 deg, RAAN / argument of perigee / mean anomaly 0..360 deg, mean motion > 0,
  epoch day of year 1..366;
- ``sgp4`` (``Satrec.twoline2rv``) initialises without an error code.

A record that fails any check is reported as a :class:`Rejection` (group, 1-based line
number of the offending line, reason) and skipped; it is never silently kept. A text
with no valid record raises :class:`TleError`.

Catalogue-level checks are separate, because they need a reference time the text does
not hold: :func:`epoch_window` rejects element sets whose epoch lies too far before or
after a reference time (a download time, a snapshot's date), :func:`median_epoch` gives a
robust date for a catalogue, and :func:`deduplicate` keeps one element set per catalog
number (the newest epoch).

Propagation (:func:`propagate_gcrs`) runs SGP4 for all satellites at once with
``sgp4.api.SatrecArray`` and converts TEME -> GCRS with astropy. Because astropy's
TEME -> ITRS -> CIRS -> GCRS chain is linear in (r, v) at a fixed time (rotations, with
velocities by finite differences of rotations), the 6x6 state map is built once per
distinct time from six basis states and applied to every satellite; this agrees with a
direct astropy transform to well below a millimetre (see tests/test_tle.py).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
from sgp4.api import Satrec, SatrecArray
from sgp4.conveniences import sat_epoch_datetime

TLE_LINE_LENGTH = 69
MINUTES_PER_DAY = 1440.0
SECONDS_PER_DAY = 86400.0
NAME_MAX_LENGTH = 24  # the TLE name line ("line 0") is 24 columns wide
# Characters of a name line: letters, digits, space and the punctuation CelesTrak/SATCAT
# names use (the 2024-12-03 snapshot has  &'()*+-./[]_ ), plus , : #
_NAME_RE = re.compile(r"[A-Za-z0-9 &'()*+,\-./:\[\]_#]+")

# GEO-regime classifier defaults (see geo_mask). Mean motion 0.9..1.1 rev/day is an
# orbital period within about +-10 % of a sidereal day (semi-major axis about -2,600 to
# +3,100 km around the geostationary radius); eccentricity below 0.1 keeps near-circular
# orbits that live in the ring and drops transfer orbits (a GTO reaching GEO has
# e ~ 0.7). Inclination is not limited by default: inclined geosynchronous objects
# (IGSO, drifting old GEO satellites) cross the ring at their nodes and are potential
# conjunction partners. For the strictly geostationary population use
# max_inclination_deg=15.
GEO_MEAN_MOTION_REV_PER_DAY = (0.9, 1.1)
GEO_MAX_ECCENTRICITY = 0.1
GEO_MAX_INCLINATION_DEG = 180.0


class TleError(ValueError):
    """A TLE text yielded no usable record (or a file could not be read)."""

    def __init__(self, message: str, rejected: Sequence[Rejection] = ()) -> None:
        super().__init__(message)
        self.rejected = list(rejected)


@dataclass(frozen=True)
class Rejection:
    """A malformed record: group, 1-based line number of the offending line, reason."""

    group: str
    line: int
    reason: str

    def to_dict(self) -> dict[str, int | str]:
        return {"line": self.line, "reason": self.reason}

    def __str__(self) -> str:
        where = f"{self.group}: " if self.group else ""
        return f"{where}line {self.line}: {self.reason}"


@dataclass(frozen=True, eq=False)
class TleRecord:
    """One validated element set."""

    name: str  # stripped name line; the catalog number text for 2-line records
    norad_id: int
    satrec: Satrec
    epoch: datetime  # UTC, timezone-aware
    line0: str | None  # the name line as read (padding kept), None for 2-line records
    line1: str
    line2: str
    line_number: int  # 1-based line number of the record's first line
    line1_number: int | None = None  # 1-based line number of line 1 (None: line_number)

    @property
    def mean_motion_rev_per_day(self) -> float:
        return self.satrec.no_kozai * MINUTES_PER_DAY / (2.0 * math.pi)

    @property
    def eccentricity(self) -> float:
        return self.satrec.ecco

    @property
    def inclination_deg(self) -> float:
        return math.degrees(self.satrec.inclo)

    @property
    def epoch_line_number(self) -> int:
        """1-based line number of line 1, which holds the epoch."""
        return self.line_number if self.line1_number is None else self.line1_number

    def lines(self) -> list[str]:
        out = [] if self.line0 is None else [self.line0]
        return out + [self.line1, self.line2]


@dataclass(frozen=True)
class Duplicate:
    """An element set dropped because another one of the same object has a newer epoch."""

    group: str
    norad_id: int
    epoch: datetime
    line: int  # 1-based line number of the dropped record's first line
    line1: str  # its line 1 as read
    kept_line: int  # 1-based line number of the record kept instead

    def to_dict(self) -> dict[str, int | str]:
        return {
            "norad_id": self.norad_id,
            "epoch_utc": self.epoch.astimezone(UTC).isoformat(),
            "line": self.line,
            "line1": self.line1,
            "kept_line": self.kept_line,
        }


@dataclass
class TleParseResult:
    """Records kept and records rejected from one text."""

    group: str
    records: list[TleRecord] = field(default_factory=list)
    rejected: list[Rejection] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self):
        return iter(self.records)

    @property
    def newest_epoch(self) -> datetime:
        return max(r.epoch for r in self.records)


# --------------------------------------------------------------------------- parsing
def tle_checksum(line: str) -> int:
    """Mod-10 checksum of the first 68 columns: digits count their value, '-' counts 1."""
    total = 0
    for ch in line[:68]:
        if ch.isdigit():
            total += int(ch)
        elif ch == "-":
            total += 1
    return total % 10


def _kind(line: str) -> int | None:
    """1 or 2 for element lines, 0 for a name line, None for a blank line."""
    s = line.strip()
    if not s:
        return None
    if s.startswith("1 ") or s == "1":
        return 1
    if s.startswith("2 ") or s == "2":
        return 2
    return 0


def name_line_problem(line: str) -> str | None:
    """None if `line` can be a name line, else why it cannot.

    The rule (applied to a line that is neither blank nor an element line, i.e. does not
    start with ``"1 "`` or ``"2 "``): once surrounding whitespace and an optional leading
    ``"0 "`` (3LE) are removed, the name must

    - be 1 to 24 characters long (the TLE name line is 24 columns wide; a broken element
      line, e.g. one that lost the space after its line number, is far longer);
    - consist of ASCII letters, digits, spaces and the punctuation ``& ' ( ) * + , - . / :
      [ ] _ #`` (no control characters, no non-ASCII text such as undecodable bytes, no
      markup such as an HTML error page's ``<`` ``>``);
    - contain at least one letter (a fragment of a wrapped element line is digits,
      spaces and signs only; every name in the 2024-12-03 CelesTrak snapshot has a
      letter, e.g. ``2021-091B``).

    A line that breaks the rule is rejected as garbage, so the element set after it is
    read as a bare 2-line set (named by its catalog number) instead of taking it as name.
    """
    name = line.strip()
    if name == "0" or name.startswith("0 "):
        name = name[2:].strip()
    if not name:
        return "it is empty after the '0 ' prefix"
    if len(name) > NAME_MAX_LENGTH:
        return f"{len(name)} characters, a name has at most {NAME_MAX_LENGTH}"
    if not _NAME_RE.fullmatch(name):
        bad = next(ch for ch in name if not _NAME_RE.fullmatch(ch))
        return f"character {bad!r} is not used in names"
    if not any(ch.isascii() and ch.isalpha() for ch in name):
        return "it has no letter"
    return None


def _num(line: str, lo: int, hi: int, what: str, lineno: int) -> float:
    """Columns lo..hi (1-based, inclusive) as a float, or ValueError naming the field."""
    text = line[lo - 1 : hi]
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"line {lineno}: {what} field {text.strip()!r} is not a number") from None


def _validate(l1: str, l2: str, n1: int, n2: int) -> tuple[str, int] | None:
    """None if lines pass the textual checks, else (reason, offending line number)."""
    for text, n, no in ((l1, 1, n1), (l2, 2, n2)):
        if len(text) != TLE_LINE_LENGTH:
            hint = " (truncated)" if len(text) < TLE_LINE_LENGTH else ""
            return (
                f"line {n} has length {len(text)}, expected {TLE_LINE_LENGTH}{hint}",
                no,
            )
    for text, n, no in ((l1, 1, n1), (l2, 2, n2)):
        if not text.isascii():
            return f"line {n} contains non-ASCII characters", no
        found = text[68]
        if not found.isdigit():
            return f"line {n} checksum character {found!r} is not a digit", no
        expected = tle_checksum(text)
        if int(found) != expected:
            return (
                f"line {n} checksum mismatch: computed {expected}, found {found}",
                no,
            )
    cat1, cat2 = l1[2:7], l2[2:7]
    if cat1 != cat2:
        return f"catalog number mismatch: line 1 has {cat1!r}, line 2 has {cat2!r}", n2
    if not cat1.strip():
        return "catalog number is blank", n1
    try:
        day = _num(l1, 21, 32, "epoch day", 1)
        if not 1.0 <= day < 367.0:
            return f"line 1 epoch day of year {day} outside 1..366", n1
        inc = _num(l2, 9, 16, "inclination", 2)
        raan = _num(l2, 18, 25, "right ascension of the node", 2)
        ecc_text = l2[26:33]
        if not ecc_text.strip().isdigit():
            return f"line 2 eccentricity field {ecc_text!r} is not 7 digits", n2
        ecc = float("0." + ecc_text.strip())
        argp = _num(l2, 35, 42, "argument of perigee", 2)
        ma = _num(l2, 44, 51, "mean anomaly", 2)
        mm = _num(l2, 53, 63, "mean motion", 2)
    except ValueError as exc:
        msg = str(exc)
        return msg, (n1 if msg.startswith("line 1") else n2)
    if not 0.0 <= inc <= 180.0:
        return f"line 2 inclination {inc} deg outside 0..180", n2
    if not 0.0 <= ecc < 1.0:
        return f"line 2 eccentricity {ecc} outside [0, 1)", n2
    for value, what in (
        (raan, "right ascension of the node"),
        (argp, "argument of perigee"),
        (ma, "mean anomaly"),
    ):
        if not 0.0 <= value <= 360.0:
            return f"line 2 {what} {value} deg outside 0..360", n2
    if not mm > 0.0:
        return f"line 2 mean motion {mm} rev/day is not positive", n2
    return None


def _build(
    name_line: str | None, l1: str, l2: str, n1: int, n2: int, first: int
) -> TleRecord | tuple[str, int]:
    bad = _validate(l1, l2, n1, n2)
    if bad is not None:
        return bad
    try:
        sat = Satrec.twoline2rv(l1, l2)
    except Exception as exc:  # sgp4's own format errors
        return f"sgp4 could not parse the element set: {exc}", n1
    if sat.error != 0:
        return f"sgp4 initialisation failed with error code {sat.error}", n2
    if not (0.0 <= sat.ecco < 1.0 and 0.0 <= sat.inclo <= math.pi and sat.no_kozai > 0.0):
        return "element values out of range after sgp4 initialisation", n2
    if name_line is None:
        name = l1[2:7].strip()
    else:
        name = name_line.strip()
        if name.startswith("0 "):
            name = name[2:].strip()
    return TleRecord(
        name=name,
        norad_id=int(sat.satnum),
        satrec=sat,
        epoch=sat_epoch_datetime(sat),
        line0=name_line,
        line1=l1,
        line2=l2,
        line_number=first,
        line1_number=n1,
    )


def parse_tle(text: str | bytes, group: str = "", *, source: str | None = None) -> TleParseResult:
    """Parse 3-line and/or 2-line element sets; malformed records are reported and skipped.

    Lines are classified as blank (ignored), element lines (``1 ...`` / ``2 ...``) or
    others. Another line is a name line only if it passes :func:`name_line_problem`
    (at most 24 characters of name text with a letter and no control, non-ASCII or markup
    characters); otherwise it is rejected as garbage ("... is not a name line ...") and
    the element set after it, if any, is read as a bare 2-line set.

    Raises TleError when no valid record is found (empty text, or every record rejected).
    """
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    where = source or group or "<text>"
    result = TleParseResult(group=group)
    rows = [(i + 1, raw.rstrip("\r")) for i, raw in enumerate(text.split("\n"))]
    rows = [(n, s) for n, s in rows if _kind(s) is not None]

    def reject(line: int, reason: str) -> None:
        result.rejected.append(Rejection(group, line, reason))

    def resync(k: int) -> int:
        # Skip stray element lines until a name line or a line 1 followed by a line 2.
        while k < len(rows):
            kind = _kind(rows[k][1])
            if kind == 0:
                return k
            if kind == 1 and k + 1 < len(rows) and _kind(rows[k + 1][1]) == 2:
                return k
            k += 1
        return k

    k = 0
    while k < len(rows):
        n, s = rows[k]
        kind = _kind(s)
        name_line: str | None = None
        first = n
        if kind == 0:
            problem = name_line_problem(s)
            if problem is not None:
                reject(n, f"line {s.strip()[:40]!r} is not a name line ({problem}); ignored")
                k += 1
                continue
            name_line = s
            k += 1
            if k >= len(rows):
                reject(n, f"name line {s.strip()!r} is not followed by element lines")
                break
            n, s = rows[k]
            kind = _kind(s)
            if kind == 0:
                reject(first, f"name line {name_line.strip()!r} is not followed by line 1")
                continue
            if kind == 2:
                reject(n, "wrong line order: found line 2 where line 1 was expected")
                k = resync(k + 1)
                continue
        elif kind == 2:
            reject(n, "wrong line order: line 2 without a preceding line 1")
            k = resync(k + 1)
            continue
        # kind == 1
        n1, l1 = n, s.rstrip()
        k += 1
        if k >= len(rows) or _kind(rows[k][1]) != 2:
            reject(n1, "line 1 is not followed by line 2 (missing line or wrong line order)")
            continue
        n2, l2 = rows[k][0], rows[k][1].rstrip()
        k += 1
        built = _build(name_line, l1, l2, n1, n2, first)
        if isinstance(built, TleRecord):
            result.records.append(built)
        else:
            reason, line = built
            reject(line, reason)

    if not result.records:
        if not rows:
            raise TleError(f"no TLE record in {where}: the input is empty")
        head = "; ".join(str(r) for r in result.rejected[:3])
        raise TleError(
            f"no valid TLE record in {where}: all {len(result.rejected)} record(s) rejected "
            f"({head})",
            result.rejected,
        )
    return result


def read_tle(path: str | Path, group: str | None = None) -> TleParseResult:
    """Parse a TLE file (group defaults to the file stem)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TleError(f"cannot read TLE file {p}: {exc}") from exc
    return parse_tle(data, group if group is not None else p.stem, source=str(p))


def format_tle(records: Iterable[TleRecord]) -> str:
    """Records back to text, one line each, newline-terminated (name lines kept as read)."""
    lines: list[str] = []
    for rec in records:
        lines.extend(rec.lines())
    return "".join(line + "\n" for line in lines)


# --------------------------------------------------------------------------- catalogue checks
def _utc(dt: datetime) -> datetime:
    return dt.astimezone(UTC) if dt.tzinfo is not None else dt.replace(tzinfo=UTC)


def median_epoch(records: Sequence[TleRecord]) -> datetime:
    """The median epoch of the records (the lower median: always one record's epoch).

    A robust date for a catalogue: a minority of element sets with wrong epochs (a
    corrupted year, a far-future prediction) cannot move it, unlike the newest epoch.
    """
    epochs = sorted(r.epoch for r in records)
    if not epochs:
        raise ValueError("median_epoch: no record")
    return epochs[(len(epochs) - 1) // 2]


def epoch_window(
    records: Sequence[TleRecord],
    reference: datetime,
    *,
    max_age_days: float,
    max_ahead_days: float,
    group: str = "",
    what: str = "reference time",
    age_key: str = "max_epoch_age_days",
    ahead_key: str = "max_epoch_ahead_days",
) -> tuple[list[TleRecord], list[Rejection]]:
    """Split records into those with reference - max_age <= epoch <= reference + max_ahead
    (kept, in order) and Rejections for the others (at the line holding the epoch).

    ``reference`` is naive-UTC or aware; ``what`` names it in the reasons (e.g. "download
    time"), ``age_key`` / ``ahead_key`` name the settings that set the bounds.
    """
    if max_age_days < 0 or max_ahead_days < 0:
        raise ValueError(
            f"epoch window bounds must be >= 0 days (got {age_key}={max_age_days}, "
            f"{ahead_key}={max_ahead_days})"
        )
    ref = _utc(reference)
    lo = ref - timedelta(days=max_age_days)
    hi = ref + timedelta(days=max_ahead_days)
    ref_text = ref.replace(microsecond=0).isoformat()
    kept: list[TleRecord] = []
    rejected: list[Rejection] = []
    for rec in records:
        if lo <= rec.epoch <= hi:
            kept.append(rec)
            continue
        days = (rec.epoch - ref).total_seconds() / SECONDS_PER_DAY
        if days > 0:
            rel = f"{days:.1f} days after the {what} {ref_text} (ahead; {ahead_key} is "
            rel += f"{max_ahead_days:g})"
        else:
            rel = f"{-days:.1f} days before the {what} {ref_text} ({age_key} is "
            rel += f"{max_age_days:g})"
        reason = f"epoch {rec.epoch.astimezone(UTC).isoformat()} is {rel}"
        rejected.append(Rejection(group, rec.epoch_line_number, reason))
    return kept, rejected


def deduplicate(
    records: Sequence[TleRecord], group: str = ""
) -> tuple[list[TleRecord], list[Duplicate]]:
    """One record per catalog number: the one with the newest epoch (the first one in the
    text on a tie). Kept records stay in text order; the dropped ones are returned in
    text order with the line of the record kept instead."""
    best: dict[int, int] = {}  # NORAD id -> index of the record kept
    for i, rec in enumerate(records):
        j = best.get(rec.norad_id)
        if j is None or rec.epoch > records[j].epoch:
            best[rec.norad_id] = i
    kept: list[TleRecord] = []
    dropped: list[Duplicate] = []
    for i, rec in enumerate(records):
        winner = records[best[rec.norad_id]]
        if best[rec.norad_id] == i:
            kept.append(rec)
        else:
            dropped.append(
                Duplicate(
                    group=group,
                    norad_id=rec.norad_id,
                    epoch=rec.epoch,
                    line=rec.line_number,
                    line1=rec.line1,
                    kept_line=winner.line_number,
                )
            )
    return kept, dropped


# --------------------------------------------------------------------------- classifier
def geo_mask(
    records: Sequence[TleRecord],
    *,
    mean_motion_rev_per_day: tuple[float, float] = GEO_MEAN_MOTION_REV_PER_DAY,
    max_eccentricity: float = GEO_MAX_ECCENTRICITY,
    max_inclination_deg: float = GEO_MAX_INCLINATION_DEG,
) -> np.ndarray:
    """Boolean mask of GEO-regime records.

    GEO regime: lo <= mean motion <= hi (rev/day), eccentricity < max_eccentricity,
    inclination <= max_inclination_deg. See the module constants for the defaults.
    """
    lo, hi = mean_motion_rev_per_day
    mm = np.array([r.mean_motion_rev_per_day for r in records], dtype=float)
    ecc = np.array([r.eccentricity for r in records], dtype=float)
    inc = np.array([r.inclination_deg for r in records], dtype=float)
    return (mm >= lo) & (mm <= hi) & (ecc < max_eccentricity) & (inc <= max_inclination_deg)


def is_geo_regime(record: TleRecord, **bounds) -> bool:
    return bool(geo_mask([record], **bounds)[0])


# --------------------------------------------------------------------------- propagation
def _as_time(times):
    from astropy.time import Time

    if isinstance(times, Time):
        return times.utc
    if isinstance(times, datetime | str):
        return Time(times, scale="utc")
    return Time(list(times), scale="utc")


def teme_to_gcrs_matrices(times) -> np.ndarray:
    """(m, 6, 6) linear maps taking TEME (r [m], v [m/s]) to GCRS at each time."""
    import astropy.units as u
    from astropy.coordinates import GCRS, TEME, CartesianDifferential, CartesianRepresentation

    t = _as_time(times)
    t = t.reshape(-1) if not t.isscalar else t.reshape(1)
    m = t.size
    scale = 1.0e7  # basis position length (m); the map is linear, the scale only sets round-off
    basis = np.zeros((6, 6))
    basis[:3, :3] = np.eye(3) * scale
    basis[3:, 3:] = np.eye(3)
    states = np.broadcast_to(basis, (m, 6, 6)).reshape(m * 6, 6)
    obstime = t[np.repeat(np.arange(m), 6)]
    rep = CartesianRepresentation(states[:, :3].T * u.m).with_differentials(
        CartesianDifferential(states[:, 3:].T * u.m / u.s)
    )
    gcrs = TEME(rep, obstime=obstime).transform_to(GCRS(obstime=obstime))
    out = np.empty((m * 6, 6))
    out[:, :3] = gcrs.cartesian.xyz.to_value(u.m).T
    out[:, 3:] = gcrs.velocity.d_xyz.to_value(u.m / u.s).T
    out = out.reshape(m, 6, 6)  # out[t, j] = image of basis state j
    out[:, :3, :] /= scale  # undo the basis scale on the position columns
    return np.transpose(out, (0, 2, 1))  # M[t] @ state


def teme_to_gcrs(r_teme_m: np.ndarray, v_teme_mps: np.ndarray, times):
    """TEME states (..., m, 3) or (n, 3) at a scalar time -> GCRS (metres, m/s)."""
    mats = teme_to_gcrs_matrices(times)
    state = np.concatenate([np.asarray(r_teme_m), np.asarray(v_teme_mps)], axis=-1)
    scalar = mats.shape[0] == 1 and state.ndim == 2
    if scalar:
        out = state @ mats[0].T
    else:
        out = np.einsum("tij,...tj->...ti", mats, state)
    return out[..., :3], out[..., 3:]


def propagate_teme(records: Sequence[TleRecord] | Sequence[Satrec], times):
    """SGP4 for every record at every time: (r [m], v [m/s], error) in TEME.

    Shapes: (n, m, 3), (n, m, 3), (n, m) for m times. Errored states are NaN.
    """
    sats = [r.satrec if isinstance(r, TleRecord) else r for r in records]
    if not sats:
        raise ValueError("propagate_teme needs at least one record")
    t = _as_time(times)
    t = t.reshape(-1) if not t.isscalar else t.reshape(1)
    err, r, v = SatrecArray(sats).sgp4(np.asarray(t.jd1, float), np.asarray(t.jd2, float))
    r = r * 1000.0
    v = v * 1000.0
    bad = err != 0
    r[bad] = np.nan
    v[bad] = np.nan
    return r, v, err


def propagate_gcrs(records: Sequence[TleRecord] | Sequence[Satrec], times):
    """SGP4 states in GCRS, metres and m/s.

    ``times``: astropy Time, datetime or ISO string (scalar -> arrays of shape (n, 3)), or
    a sequence / array Time of m times (-> shape (n, m, 3)). States whose SGP4 call
    returned an error are NaN.
    """
    t = _as_time(times)
    r, v, _ = propagate_teme(records, t)
    rg, vg = teme_to_gcrs(r, v, t)
    if t.isscalar:
        return rg[:, 0, :], vg[:, 0, :]
    return rg, vg
