"""Fetch CelesTrak TLE groups, with cache, snapshot and synthetic fallbacks.

For every group in ``tle.groups`` one source is used, in this order:

1. ``cache``: ``<out>/<group>.tle`` exists, its sha256 matches ``manifest.json``, and the
   manifest says it was retrieved from CelesTrak (same URL) less than
   ``min_refetch_interval_s`` ago (CelesTrak asks for no more than one download of a
   group per 2 hours). The original retrieval time is kept, so the window never slides.
2. ``celestrak``: ``GET {base_url}?GROUP={group}&FORMAT=tle`` with a descriptive
   User-Agent, a timeout, and retries with exponential back-off
   (``backoff_s * 2**attempt``) on connection errors, timeouts, HTTP 429 and 5xx. A DNS
   failure is not retried, and once the network is found unreachable the remaining
   groups skip it. Other HTTP errors, a body without any valid TLE, or one with no
   element set in the epoch window fall back for that group only.
3. ``snapshot``: the file ``tle.snapshot_files[group]`` in ``tle.snapshot_dir``
   (a relative one is taken from ``fetch_tle_groups(root=...)``, default the repo
   root). For group ``geo`` the file (the snapshot's
   ``active.tle``: all active satellites) is cut to the GEO regime with
   :func:`satavoid.astro.tle.geo_mask` and the ``tle.geo_*`` bounds.
4. ``synthetic``: a seeded catalog in the same 3-line format with valid checksums:
   near-GEO objects for ``geo``, LEO debris for the other groups; deterministic bytes
   for a given seed, counts and epoch.

Sources 1-2 are skipped when ``tle.offline`` is true. Cache and live data only are
wall-clock dependent: ``retrieved_utc`` is the download time for live data (kept by the
cache, whose file is re-checked against it), the snapshot's date for a snapshot (the
median epoch of its file, e.g. of the whole ``active.tle`` for ``geo``: a few wrong
epochs cannot move it) and ``tle.synthetic_epoch_utc`` for the synthetic catalog, so
offline runs are byte-reproducible.

Every source's records then pass two catalogue checks (:mod:`satavoid.astro.tle`):

- epoch window: an element set whose epoch is more than ``tle.max_epoch_age_days``
  before or ``tle.max_epoch_ahead_days`` after ``retrieved_utc`` is rejected (it goes
  into ``rejected`` with the reason), so one element set dated 2055 cannot move the
  catalogue's date. A source left with no record in the window falls back;
- de-duplication: one element set per catalog number, the newest epoch (applied after
  the window, so a far-future copy cannot displace a valid one); each dropped one is
  listed in ``duplicates`` (norad_id, epoch_utc, line, line1, kept_line).

Line numbers refer to the source text (the download, or the snapshot file). The group
file is the source bytes unchanged when neither check removed anything (a live download
is stored as fetched), else the kept records re-written by
:func:`satavoid.astro.tle.format_tle`; ``records`` always equals what the file parses
to. For the snapshot's ``geo`` group, both checks run on the whole file before the
GEO-regime cut.

Every file is written atomically (temporary file in the same folder, then
``os.replace``) and ``manifest.json`` records, per group: source, url, retrieved_utc,
sha256, records, rejected records (line, reason), duplicates and ``fallback_reason``:
null for celestrak and cache, otherwise why each better source was not used, e.g.
``"celestrak: tle.offline is true; snapshot: file x/active.tle not found"`` (DNS
failure, HTTP status, timeout, no usable TLE in the response, offline flag, snapshot
file missing or unusable). Network trouble never raises; the source used for each group
is logged and printed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import socket
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import requests

from satavoid.astro.tle import (
    Duplicate,
    Rejection,
    TleError,
    TleParseResult,
    TleRecord,
    deduplicate,
    epoch_window,
    format_tle,
    geo_mask,
    median_epoch,
    parse_tle,
    tle_checksum,
)
from satavoid.config import REPO_ROOT, TleConfig
from satavoid.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
RETRY_STATUS = frozenset({429, 500, 502, 503, 504})
SOURCES = ("celestrak", "cache", "snapshot", "synthetic")

# Inclinations (deg) of the breakup clouds CelesTrak publishes, for synthetic debris.
_DEBRIS_INCLINATION_DEG = {
    "cosmos-2251-debris": 74.0,
    "fengyun-1c-debris": 98.9,
    "iridium-33-debris": 86.4,
    "cosmos-1408-debris": 82.6,
}
_SYNTHETIC_FIRST_NORAD = 80000  # synthetic objects use catalog numbers 80000..99999


class FetchError(RuntimeError):
    """A download failed for this group (HTTP error, retries exhausted)."""


class NetworkUnavailable(FetchError):
    """The network or CelesTrak cannot be reached (DNS failure, connection, timeout)."""


@dataclass(frozen=True)
class GroupResult:
    group: str
    source: str
    url: str
    retrieved_utc: str
    sha256: str
    records: int
    rejected: list[dict[str, Any]]
    path: Path
    duplicates: list[dict[str, Any]]
    fallback_reason: str | None  # None for celestrak / cache

    def manifest_entry(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "url": self.url,
            "retrieved_utc": self.retrieved_utc,
            "sha256": self.sha256,
            "records": self.records,
            "rejected": self.rejected,
            "duplicates": self.duplicates,
            "fallback_reason": self.fallback_reason,
        }


@dataclass(frozen=True)
class Screened:
    """A source's records after the epoch window and de-duplication."""

    data: bytes  # the bytes to write: the source unchanged, or the kept records re-written
    records: list[TleRecord]
    rejected: list[Rejection]  # malformed (parser) and out-of-window, by line
    duplicates: list[Duplicate]
    changed: bool  # the window or de-duplication removed something


def screen(
    cfg: TleConfig, parsed: TleParseResult, data: bytes, reference: datetime, what: str
) -> Screened:
    """Apply the tle.max_epoch_* window around `reference`, then keep one element set per
    catalog number (the newest). Raises TleError if no record is left in the window."""
    kept, outside = epoch_window(
        parsed.records,
        reference,
        max_age_days=cfg.max_epoch_age_days,
        max_ahead_days=cfg.max_epoch_ahead_days,
        group=parsed.group,
        what=what,
        age_key="tle.max_epoch_age_days",
        ahead_key="tle.max_epoch_ahead_days",
    )
    rejected = sorted(parsed.rejected + outside, key=lambda r: r.line)
    if not kept:
        raise TleError(
            f"all {len(parsed.records)} valid element set(s) are outside the epoch window "
            f"({cfg.max_epoch_age_days:g} days before to {cfg.max_epoch_ahead_days:g} days "
            f"after the {what} {iso_utc(reference)}: tle.max_epoch_age_days, "
            f"tle.max_epoch_ahead_days); first: {outside[0]}",
            rejected,
        )
    kept, dups = deduplicate(kept, parsed.group)
    changed = bool(outside or dups)
    out = format_tle(kept).encode("ascii") if changed else data
    return Screened(out, kept, rejected, dups, changed)


# --------------------------------------------------------------------------- helpers
def group_url(base_url: str, group: str) -> str:
    return f"{base_url}?GROUP={group}&FORMAT=tle"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def as_utc(dt: datetime) -> datetime:
    """Aware UTC datetime; a naive one is taken as UTC (not as local time)."""
    return dt.astimezone(UTC) if dt.tzinfo is not None else dt.replace(tzinfo=UTC)


def iso_utc(dt: datetime) -> str:
    return as_utc(dt).replace(microsecond=0).isoformat()


def _reason(exc: BaseException | str, limit: int = 400) -> str:
    """An exception message fit for the manifest: one line, no object addresses (they
    change every run and would break byte-reproducible manifests), bounded length."""
    text = " ".join(str(exc).split())
    text = re.sub(r" (object )?at 0x[0-9a-fA-F]+", "", text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_dns_failure(exc: BaseException) -> bool:
    """True if a requests/urllib3 exception chain contains a name-resolution failure."""
    seen: set[int] = set()
    stack: list[Any] = [exc]
    while stack:
        e = stack.pop()
        if e is None or id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, socket.gaierror) or type(e).__name__ == "NameResolutionError":
            return True
        if isinstance(e, BaseException):
            stack.extend([e.__cause__, e.__context__, getattr(e, "reason", None)])
            stack.extend(a for a in e.args if isinstance(a, BaseException))
    return False


def _report(msg: str, level: int = logging.INFO) -> None:
    log.log(level, msg)
    print(f"[fetch_tle] {msg}", flush=True)


# --------------------------------------------------------------------------- download
def make_session(cfg: TleConfig) -> requests.Session:
    session = requests.Session()
    session.headers.update({"User-Agent": cfg.user_agent, "Accept": "text/plain"})
    return session


def download(
    session: requests.Session,
    url: str,
    *,
    timeout_s: float,
    retries: int,
    backoff_s: float,
    sleep: Callable[[float], None] | None = None,
) -> bytes:
    """GET url; retry transient failures with exponential back-off.

    Raises NetworkUnavailable (DNS failure, or connection errors / timeouts on every
    attempt) or FetchError (other HTTP errors, retries exhausted on HTTP 429/5xx).
    """
    sleep = sleep or time.sleep
    attempts = retries + 1
    last: str = ""
    network_trouble = False
    for attempt in range(attempts):
        try:
            resp = session.get(url, timeout=timeout_s)
        except (requests.ConnectionError, requests.Timeout) as exc:
            if _is_dns_failure(exc):
                raise NetworkUnavailable(f"cannot resolve host for {url}: {exc}") from exc
            network_trouble = True
            last = f"{type(exc).__name__}: {exc}"
        except requests.RequestException as exc:
            network_trouble = False
            last = f"{type(exc).__name__}: {exc}"
        else:
            status = resp.status_code
            if status == 200:
                return resp.content
            network_trouble = False
            last = f"HTTP {status}"
            if status not in RETRY_STATUS:
                hint = (
                    " (CelesTrak refuses clients that download too often)" if status == 403 else ""
                )
                raise FetchError(f"HTTP {status} for {url}{hint}")
        if attempt + 1 < attempts:
            delay = backoff_s * 2.0**attempt
            log.warning(
                "attempt %d/%d for %s failed (%s); retrying in %.1f s",
                attempt + 1,
                attempts,
                url,
                last,
                delay,
            )
            sleep(delay)
    msg = f"{url}: {attempts} attempt(s) failed, last: {last}"
    if network_trouble:
        raise NetworkUnavailable(msg)
    raise FetchError(msg)


# --------------------------------------------------------------------------- synthetic
def _tle_exp(x: float) -> str:
    """TLE 'assumed decimal point' exponent field (8 chars), e.g. 0.00016409 -> ' 16409-3'."""
    if x == 0.0:
        return " 00000+0"
    sign = "-" if x < 0 else " "
    mant, exp = abs(x), 0
    while mant >= 1.0:
        mant /= 10.0
        exp += 1
    while mant < 0.1:
        mant *= 10.0
        exp -= 1
    digits = int(round(mant * 1e5))
    if digits >= 100000:
        digits //= 10
        exp += 1
    if not -9 <= exp <= 9:
        return " 00000+0"
    return f"{sign}{digits:05d}{'-' if exp < 0 else '+'}{abs(exp)}"


def _tle_ndot(x: float) -> str:
    """First derivative of mean motion / 2 field (10 chars), e.g. ' .00001595'."""
    text = f"{abs(x):.8f}"
    if not text.startswith("0."):
        raise ValueError(f"ndot {x} does not fit the TLE field")
    return ("-" if x < 0 else " ") + text[1:]


def _piece(i: int) -> str:
    """0 -> A, 25 -> Z, 26 -> AA ... (launch piece letters)."""
    out = ""
    i += 1
    while i > 0:
        i, r = divmod(i - 1, 26)
        out = chr(ord("A") + r) + out
    return out


def _with_checksum(line68: str) -> str:
    if len(line68) != 68:
        raise AssertionError(f"TLE line body must be 68 chars, got {len(line68)}: {line68!r}")
    return line68 + str(tle_checksum(line68))


def _angle(x: float) -> float:
    v = round(float(x) % 360.0, 4)
    return 0.0 if v >= 360.0 else v


def synthetic_tle(
    group: str,
    count: int,
    seed: int,
    *,
    epoch_utc: datetime,
    first_norad: int = _SYNTHETIC_FIRST_NORAD,
    launch_number: int = 1,
) -> bytes:
    """A seeded 3-line catalog: near-GEO objects for 'geo', LEO debris otherwise."""
    if first_norad + count - 1 > 99999:
        raise ValueError("synthetic catalog numbers would exceed 99999; lower the counts")
    rng = np.random.default_rng([seed, zlib.crc32(group.encode())])
    is_geo = group == "geo"
    epoch_utc = epoch_utc.astimezone(UTC) if epoch_utc.tzinfo else epoch_utc.replace(tzinfo=UTC)
    lines: list[str] = []
    for i in range(count):
        # epoch: up to two days before the catalog epoch; the first object is at the epoch
        age_days = 0.0 if i == 0 else float(rng.uniform(0.0, 2.0))
        ep = epoch_utc - timedelta(days=age_days)
        start = datetime(ep.year, 1, 1, tzinfo=UTC)
        doy = 1.0 + (ep - start).total_seconds() / 86400.0
        doy = round(doy, 8)
        epoch_field = f"{ep.year % 100:02d}{doy:012.8f}"
        if is_geo:
            if rng.uniform() < 0.7:  # station-kept
                mm = 1.00273791 + float(rng.normal(0.0, 1e-4))
                inc = float(rng.uniform(0.0, 0.1))
                ecc = float(rng.uniform(0.0, 5e-4))
            else:  # drifting / retired, inclined by luni-solar perturbations
                mm = float(rng.uniform(0.985, 1.015))
                inc = float(rng.uniform(0.0, 15.0))
                ecc = float(rng.uniform(0.0, 5e-3))
            ndot = float(rng.uniform(-3e-6, 3e-6))
            bstar = 0.0
            name = f"SYNTH GEO {i + 1:04d}"
        else:
            mm = float(rng.uniform(13.5, 15.3))
            inc = _DEBRIS_INCLINATION_DEG.get(group, 80.0) + float(rng.normal(0.0, 0.5))
            ecc = float(rng.uniform(0.0, 0.02))
            ndot = float(rng.uniform(0.0, 2e-4))
            bstar = float(rng.uniform(5e-5, 5e-3))
            name = f"SYNTH DEB {i + 1:04d}"
        raan, argp, ma = (_angle(a) for a in rng.uniform(0.0, 360.0, size=3))
        rev = int(rng.integers(1, 20000 if is_geo else 100000))
        norad = first_norad + i
        intl = f"99{launch_number % 1000:03d}{_piece(i):<3s}"
        l1 = _with_checksum(
            f"1 {norad:05d}U {intl:<8s} {epoch_field:14s} {_tle_ndot(ndot)} {' 00000+0'} "
            f"{_tle_exp(bstar)} 0  999"
        )
        ecc_field = f"{int(round(ecc * 1e7)):07d}"
        l2 = _with_checksum(
            f"2 {norad:05d} {min(max(inc, 0.0), 180.0):8.4f} {raan:8.4f} {ecc_field} "
            f"{argp:8.4f} {ma:8.4f} {mm:11.8f}{rev:5d}"
        )
        lines += [name.ljust(24), l1, l2]
    return "".join(s + "\n" for s in lines).encode("ascii")


# --------------------------------------------------------------------------- manifest
def read_manifest(out_dir: Path) -> dict[str, Any]:
    p = Path(out_dir) / MANIFEST
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        log.warning("ignoring unreadable %s: %s", p, exc)
        return {}
    groups = data.get("groups") if isinstance(data, dict) else None
    return groups if isinstance(groups, dict) else {}


def _fresh_cache(
    entry: Any, url: str, path: Path, now: datetime, max_age_s: float
) -> tuple[bytes, str] | None:
    """(file bytes, original retrieval time) if the cached live download can be reused."""
    if not isinstance(entry, dict) or entry.get("source") not in ("celestrak", "cache"):
        return None
    if entry.get("url") != url or not path.exists():
        return None
    try:
        retrieved = datetime.fromisoformat(str(entry.get("retrieved_utc")))
    except ValueError:
        return None
    if retrieved.tzinfo is None:
        retrieved = retrieved.replace(tzinfo=UTC)
    age = (now - retrieved).total_seconds()
    if not 0.0 <= age < max_age_s:
        return None
    data = path.read_bytes()
    if sha256_bytes(data) != entry.get("sha256"):
        log.warning("%s does not match its manifest sha256; not reusing it", path)
        return None
    return data, str(entry["retrieved_utc"])


# --------------------------------------------------------------------------- main entry
@dataclass(frozen=True)
class _Source:
    screened: Screened  # .data: the bytes to write
    url: str
    retrieved_utc: str
    note: str | None = None


def _snapshot(cfg: TleConfig, group: str, root: Path) -> _Source | str:
    """The group from the snapshot, or why the snapshot cannot provide it."""
    if not cfg.snapshot_dir:
        return "no tle.snapshot_dir configured"
    fname = cfg.snapshot_files.get(group)
    if fname is None:
        return f"no file mapped for {group} in tle.snapshot_files"
    sdir = Path(cfg.snapshot_dir)
    path = sdir / fname if sdir.is_absolute() else Path(root) / sdir / fname
    label = (sdir / fname).as_posix()
    if not path.is_file():
        log.info("%s: snapshot file %s not found", group, path)
        return f"file {label} not found"
    try:
        raw = path.read_bytes()
    except OSError as exc:
        return f"cannot read {label}: {_reason(exc)}"
    try:
        parsed = parse_tle(raw, group, source=label)
        # the snapshot's date: the median epoch of the whole file (robust to outliers)
        reference = median_epoch(parsed.records)
        scr = screen(cfg, parsed, raw, reference, "snapshot date")
    except TleError as exc:
        return f"{label} unusable: {_reason(exc)}"
    retrieved = iso_utc(reference)
    if group != "geo":
        return _Source(scr, label, retrieved)
    mask = geo_mask(
        scr.records,
        mean_motion_rev_per_day=cfg.geo_mean_motion_rev_per_day,
        max_eccentricity=cfg.geo_max_eccentricity,
        max_inclination_deg=cfg.geo_max_inclination_deg,
    )
    kept = [r for r, keep in zip(scr.records, mask) if keep]
    if not kept:
        return f"{label} holds no GEO-regime object"
    lo, hi = cfg.geo_mean_motion_rev_per_day
    note = (
        f"GEO regime cut of {len(scr.records)} records: mean motion {lo}..{hi} rev/day, "
        f"e < {cfg.geo_max_eccentricity}, i <= {cfg.geo_max_inclination_deg} deg"
    )
    cut = Screened(format_tle(kept).encode("ascii"), kept, scr.rejected, scr.duplicates, True)
    return _Source(cut, label, retrieved, note)


def _from_cache(
    cfg: TleConfig, group: str, entry: Any, url: str, path: Path, now: datetime
) -> tuple[_Source, bool] | None:
    """The cached live download (and whether it had to be re-screened), or None."""
    cached = _fresh_cache(entry, url, path, now, cfg.min_refetch_interval_s)
    if cached is None:
        return None
    data, retrieved = cached
    try:
        parsed = parse_tle(data, group, source=str(path))
        scr = screen(cfg, parsed, data, datetime.fromisoformat(retrieved), "download time")
    except (TleError, ValueError):
        return None
    if not scr.changed:
        # the file was screened when it was downloaded: keep that download's lists
        prev_rej, prev_dup = entry.get("rejected"), entry.get("duplicates")
        if isinstance(prev_rej, list) and isinstance(prev_dup, list):
            return _Source(scr, url, retrieved), False
    return _Source(scr, url, retrieved), True


def fetch_tle_groups(
    cfg: TleConfig,
    out_dir: str | Path | None = None,
    *,
    root: str | Path = REPO_ROOT,
    session: requests.Session | None = None,
    now: Callable[[], datetime] | None = None,
    sleep: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Fetch every group of cfg into out_dir (default root/cfg.out_dir); return the manifest.

    ``root`` is the folder a relative ``tle.snapshot_dir`` (and the default out_dir) is
    taken from. Never raises on network trouble; see the module docstring for the
    source order and the checks.
    """
    root = Path(root)
    out = Path(out_dir) if out_dir is not None else root / cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    clock = now or (lambda: datetime.now(UTC))
    previous = read_manifest(out)
    # why CelesTrak is not contacted (any more): None while it may be
    network_down: str | None = "tle.offline is true" if cfg.offline else None
    if cfg.offline:
        _report("tle.offline is true: CelesTrak is not contacted")
    sess = session
    synth_next = _SYNTHETIC_FIRST_NORAD
    results: dict[str, GroupResult] = {}

    for gi, group in enumerate(cfg.groups):
        url = group_url(cfg.base_url, group)
        path = out / f"{group}.tle"
        result: GroupResult | None = None
        net_reason: str | None = network_down  # why celestrak was not used for this group

        if not cfg.offline:
            hit = _from_cache(cfg, group, previous.get(group), url, path, clock())
            if hit is not None:
                src, rescreened = hit
                if rescreened:
                    atomic_write_bytes(path, src.screened.data)
                    rej = [r.to_dict() for r in src.screened.rejected]
                    dup = [d.to_dict() for d in src.screened.duplicates]
                else:
                    rej, dup = previous[group]["rejected"], previous[group]["duplicates"]
                result = _result(group, "cache", src, path, None, rejected=rej, duplicates=dup)
                _report(
                    f"{group}: cache ({result.records} records, retrieved {src.retrieved_utc}, "
                    f"less than {cfg.min_refetch_interval_s:.0f} s ago; not re-downloaded)"
                )

        if result is None and network_down is None:
            if sess is None:
                sess = make_session(cfg)
            try:
                data = download(
                    sess,
                    url,
                    timeout_s=cfg.timeout_s,
                    retries=cfg.retries,
                    backoff_s=cfg.backoff_s,
                    sleep=sleep,
                )
                when = clock()
                parsed = parse_tle(data, group, source=url)
                scr = screen(cfg, parsed, data, when, "download time")
            except NetworkUnavailable as exc:
                network_down = (
                    f"network unavailable, not tried (found unreachable while fetching "
                    f"{group}: {_reason(exc)})"
                )
                net_reason = f"network unavailable: {_reason(exc)}"
                _report(
                    f"{group}: network unavailable ({exc}); offline from here on", logging.WARNING
                )
            except FetchError as exc:
                net_reason = f"download failed: {_reason(exc)}"
                _report(f"{group}: download failed ({exc})", logging.WARNING)
            except TleError as exc:
                net_reason = f"no usable TLE in the response: {_reason(exc)}"
                _report(f"{group}: CelesTrak returned no usable TLE ({exc})", logging.WARNING)
            else:
                atomic_write_bytes(path, scr.data)
                src = _Source(scr, url, iso_utc(when))
                result = _result(group, "celestrak", src, path, None)
                _report(
                    f"{group}: celestrak ({result.records} records, "
                    f"{len(result.rejected)} rejected, {len(result.duplicates)} duplicates) "
                    f"<- {url}"
                )
        why = f"celestrak: {net_reason}"

        if result is None:
            snap = _snapshot(cfg, group, root)
            if isinstance(snap, str):
                why += f"; snapshot: {snap}"
                _report(f"{group}: no snapshot ({snap})")
            else:
                atomic_write_bytes(path, snap.screened.data)
                result = _result(group, "snapshot", snap, path, why)
                extra = f"; {snap.note}" if snap.note else ""
                _report(
                    f"{group}: snapshot ({result.records} records, "
                    f"{len(result.rejected)} rejected, {len(result.duplicates)} duplicates) "
                    f"<- {snap.url}{extra} [{why}]"
                )

        if result is None:
            count = cfg.synthetic_geo_count if group == "geo" else cfg.synthetic_debris_count
            epoch = as_utc(datetime.fromisoformat(cfg.synthetic_epoch_utc))
            data = synthetic_tle(
                group,
                count,
                cfg.synthetic_seed,
                epoch_utc=epoch,
                first_norad=synth_next,
                launch_number=gi + 1,
            )
            parsed = parse_tle(data, group, source="synthetic")
            scr = screen(cfg, parsed, data, epoch, "synthetic epoch")
            label = f"synthetic:{group}?seed={cfg.synthetic_seed}&count={count}"
            atomic_write_bytes(path, scr.data)
            synth = _Source(scr, label, iso_utc(epoch))
            result = _result(group, "synthetic", synth, path, why)
            synth_next += count  # the next group's synthetic catalog numbers follow on
            _report(
                f"{group}: synthetic ({result.records} records, seed {cfg.synthetic_seed}) [{why}]",
                logging.WARNING,
            )
        results[group] = result

    manifest = {"groups": {g: r.manifest_entry() for g, r in results.items()}}
    blob = (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()
    atomic_write_bytes(out / MANIFEST, blob)
    return manifest


def _result(
    group: str,
    source: str,
    src: _Source,
    path: Path,
    fallback_reason: str | None,
    *,
    rejected: list[dict[str, Any]] | None = None,
    duplicates: list[dict[str, Any]] | None = None,
) -> GroupResult:
    scr = src.screened
    if rejected is None:
        for rej in scr.rejected:
            log.warning("%s: rejected record at line %d: %s", group, rej.line, rej.reason)
        rejected = [r.to_dict() for r in scr.rejected]
    if duplicates is None:
        for dup in scr.duplicates:
            log.warning(
                "%s: duplicate of NORAD %d at line %d dropped (newer epoch at line %d)",
                group,
                dup.norad_id,
                dup.line,
                dup.kept_line,
            )
        duplicates = [d.to_dict() for d in scr.duplicates]
    return GroupResult(
        group=group,
        source=source,
        url=src.url,
        retrieved_utc=src.retrieved_utc,
        sha256=sha256_bytes(scr.data),
        records=len(scr.records),
        rejected=rejected,
        path=path,
        duplicates=duplicates,
        fallback_reason=fallback_reason,
    )
