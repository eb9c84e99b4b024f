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
   groups skip it. Other HTTP errors and a body without any valid TLE fall back for
   that group only.
3. ``snapshot``: the file ``tle.snapshot_files[group]`` in ``tle.snapshot_dir``
   (relative to the repo root). For group ``geo`` the file (the snapshot's
   ``active.tle``: all active satellites) is cut to the GEO regime with
   :func:`satavoid.astro.tle.geo_mask` and the ``tle.geo_*`` bounds.
4. ``synthetic``: a seeded catalog in the same 3-line format with valid checksums:
   near-GEO objects for ``geo``, LEO debris for the other groups; deterministic bytes
   for a given seed, counts and epoch.

Sources 1-2 are skipped when ``tle.offline`` is true. Cache and live data only are
wall-clock dependent: for snapshot and synthetic sources ``retrieved_utc`` is the epoch
of the newest element set in the file, so offline runs are byte-reproducible.

Every file is written atomically (temporary file in the same folder, then
``os.replace``) and ``manifest.json`` records, per group: source, url, retrieved_utc,
sha256, records and rejected records (line, reason). Network trouble never raises;
the source used for each group is logged and printed.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import tempfile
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
    TleError,
    TleParseResult,
    format_tle,
    geo_mask,
    parse_tle,
    tle_checksum,
)
from satavoid.config import REPO_ROOT, TleConfig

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

    def manifest_entry(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "url": self.url,
            "retrieved_utc": self.retrieved_utc,
            "sha256": self.sha256,
            "records": self.records,
            "rejected": self.rejected,
        }


# --------------------------------------------------------------------------- helpers
def group_url(base_url: str, group: str) -> str:
    return f"{base_url}?GROUP={group}&FORMAT=tle"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def iso_utc(dt: datetime) -> str:
    return dt.astimezone(UTC).replace(microsecond=0).isoformat()


def atomic_write(path: Path, data: bytes) -> None:
    """Write bytes to path via a temporary file in the same folder and os.replace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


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
def _snapshot(
    cfg: TleConfig, group: str, root: Path
) -> tuple[bytes, TleParseResult, str, str | None] | None:
    """(bytes to write, parse result, url label, note) from the snapshot, or None."""
    if not cfg.snapshot_dir:
        log.info("%s: no tle.snapshot_dir configured", group)
        return None
    fname = cfg.snapshot_files.get(group)
    if fname is None:
        log.info("%s: no snapshot file mapped in tle.snapshot_files", group)
        return None
    sdir = Path(cfg.snapshot_dir)
    path = sdir / fname if sdir.is_absolute() else Path(root) / sdir / fname
    label = (sdir / fname).as_posix()
    if not path.is_file():
        log.info("%s: snapshot file %s not found", group, path)
        return None
    raw = path.read_bytes()
    try:
        parsed = parse_tle(raw, group, source=str(path))
    except TleError as exc:
        _report(f"{group}: snapshot {label} unusable: {exc}", logging.WARNING)
        return None
    if group != "geo":
        return raw, parsed, label, None
    mask = geo_mask(
        parsed.records,
        mean_motion_rev_per_day=cfg.geo_mean_motion_rev_per_day,
        max_eccentricity=cfg.geo_max_eccentricity,
        max_inclination_deg=cfg.geo_max_inclination_deg,
    )
    kept = [r for r, keep in zip(parsed.records, mask) if keep]
    if not kept:
        _report(f"{group}: snapshot {label} holds no GEO-regime object", logging.WARNING)
        return None
    lo, hi = cfg.geo_mean_motion_rev_per_day
    note = (
        f"GEO regime cut of {len(parsed.records)} records: mean motion {lo}..{hi} rev/day, "
        f"e < {cfg.geo_max_eccentricity}, i <= {cfg.geo_max_inclination_deg} deg"
    )
    parsed = TleParseResult(group=group, records=kept, rejected=parsed.rejected)
    return format_tle(kept).encode("ascii"), parsed, label, note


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

    Never raises on network trouble; see the module docstring for the source order.
    """
    root = Path(root)
    out = Path(out_dir) if out_dir is not None else root / cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    clock = now or (lambda: datetime.now(UTC))
    previous = read_manifest(out)
    network_ok = not cfg.offline
    if cfg.offline:
        _report("tle.offline is true: CelesTrak is not contacted")
    sess = session
    synth_next = _SYNTHETIC_FIRST_NORAD
    results: dict[str, GroupResult] = {}

    for gi, group in enumerate(cfg.groups):
        url = group_url(cfg.base_url, group)
        path = out / f"{group}.tle"
        result: GroupResult | None = None

        if not cfg.offline:
            cached = _fresh_cache(
                previous.get(group), url, path, clock(), cfg.min_refetch_interval_s
            )
            if cached is not None:
                data, retrieved = cached
                try:
                    parsed = parse_tle(data, group, source=str(path))
                except TleError:
                    parsed = None
                if parsed is not None:
                    result = _result(group, "cache", url, retrieved, data, parsed, path)
                    _report(
                        f"{group}: cache ({result.records} records, retrieved {retrieved}, "
                        f"less than {cfg.min_refetch_interval_s:.0f} s ago; not re-downloaded)"
                    )

        if result is None and network_ok:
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
                retrieved = iso_utc(clock())
                parsed = parse_tle(data, group, source=url)
            except NetworkUnavailable as exc:
                network_ok = False
                _report(
                    f"{group}: network unavailable ({exc}); offline from here on", logging.WARNING
                )
            except FetchError as exc:
                _report(f"{group}: download failed ({exc})", logging.WARNING)
            except TleError as exc:
                _report(f"{group}: CelesTrak returned no usable TLE ({exc})", logging.WARNING)
            else:
                atomic_write(path, data)
                result = _result(group, "celestrak", url, retrieved, data, parsed, path)
                _report(
                    f"{group}: celestrak ({result.records} records, "
                    f"{len(result.rejected)} rejected) <- {url}"
                )

        if result is None:
            snap = _snapshot(cfg, group, root)
            if snap is not None:
                data, parsed, label, note = snap
                retrieved = iso_utc(parsed.newest_epoch)
                atomic_write(path, data)
                result = _result(group, "snapshot", label, retrieved, data, parsed, path)
                extra = f"; {note}" if note else ""
                _report(
                    f"{group}: snapshot ({result.records} records, "
                    f"{len(result.rejected)} rejected) <- {label}{extra}"
                )

        if result is None:
            count = cfg.synthetic_geo_count if group == "geo" else cfg.synthetic_debris_count
            epoch = datetime.fromisoformat(cfg.synthetic_epoch_utc)
            data = synthetic_tle(
                group,
                count,
                cfg.synthetic_seed,
                epoch_utc=epoch,
                first_norad=synth_next,
                launch_number=gi + 1,
            )
            parsed = parse_tle(data, group, source="synthetic")
            label = f"synthetic:{group}?seed={cfg.synthetic_seed}&count={count}"
            retrieved = iso_utc(parsed.newest_epoch)
            atomic_write(path, data)
            result = _result(group, "synthetic", label, retrieved, data, parsed, path)
            _report(
                f"{group}: synthetic ({result.records} records, seed {cfg.synthetic_seed}; "
                "no network and no snapshot)",
                logging.WARNING,
            )
        if result.source == "synthetic":
            synth_next += result.records
        results[group] = result

    manifest = {"groups": {g: r.manifest_entry() for g, r in results.items()}}
    blob = (json.dumps(manifest, indent=2, sort_keys=True) + "\n").encode()
    atomic_write(out / MANIFEST, blob)
    return manifest


def _result(
    group: str,
    source: str,
    url: str,
    retrieved: str,
    data: bytes,
    parsed: TleParseResult,
    path: Path,
) -> GroupResult:
    for rej in parsed.rejected:
        log.warning("%s: rejected record at line %d: %s", group, rej.line, rej.reason)
    return GroupResult(
        group=group,
        source=source,
        url=url,
        retrieved_utc=retrieved,
        sha256=sha256_bytes(data),
        records=len(parsed.records),
        rejected=[r.to_dict() for r in parsed.rejected],
        path=path,
    )
