"""fetch_tle: CelesTrak download, cache, snapshot and synthetic fallbacks (network mocked)."""

from __future__ import annotations

import hashlib
import json
import socket
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
import requests

import satavoid.config
from satavoid.astro import celestrak
from satavoid.astro.celestrak import fetch_tle_groups, group_url, synthetic_tle
from satavoid.astro.tle import median_epoch, parse_tle, read_tle, tle_checksum
from satavoid.config import TleConfig

REPO = Path(satavoid.config.REPO_ROOT)
SNAPSHOT = REPO.parent / "shared" / "data" / "celestrak-2024-12-03"
EPOCH = datetime(2024, 12, 3, tzinfo=UTC)
T0 = datetime(2026, 1, 10, 12, 0, 0, tzinfo=UTC)
LIVE_EPOCH = T0 - timedelta(hours=6)  # newest element set of a live download at T0
GROUPS = ("geo", "cosmos-2251-debris", "iridium-33-debris")
ENTRY_KEYS = {
    "source",
    "url",
    "retrieved_utc",
    "sha256",
    "records",
    "rejected",
    "duplicates",
    "fallback_reason",
}


def _payload(
    group: str, n: int = 5, seed: int = 99, epoch: datetime = EPOCH, first_norad: int = 80000
) -> bytes:
    return synthetic_tle(group, n, seed, epoch_utc=epoch, first_norad=first_norad)


def _live(group: str, n: int = 5) -> bytes:
    """What the fake CelesTrak serves: element sets up to two days before the download."""
    return _payload(group, n, epoch=LIVE_EPOCH)


def _fix(line: str) -> str:
    return line[:68] + str(tle_checksum(line))


def _with_epoch(line1: str, when: datetime) -> str:
    start = datetime(when.year, 1, 1, tzinfo=UTC)
    doy = 1.0 + (when - start).total_seconds() / 86400.0
    return _fix(line1[:18] + f"{when.year % 100:02d}{doy:012.8f}" + line1[32:])


class FakeResponse:
    def __init__(self, status: int = 200, content: bytes = b"") -> None:
        self.status_code = status
        self.content = content


class FakeNet:
    """Stands in for requests.Session.get; `plan` maps a call index to an outcome."""

    def __init__(self, plan=None, default=None) -> None:
        self.calls: list[tuple[str, dict, dict]] = []
        self.plan = dict(plan or {})
        self.default = default

    def __call__(self, session, url, **kw):
        i = len(self.calls)
        self.calls.append((url, kw, dict(session.headers)))
        outcome = self.plan.get(i, self.default)
        if outcome is None:  # success: a TLE body for the requested group
            group = url.split("GROUP=")[1].split("&")[0]
            return FakeResponse(200, _live(group))
        if isinstance(outcome, BaseException):
            raise outcome
        if callable(outcome):
            return outcome(url)
        return outcome


def _dns_error() -> requests.ConnectionError:
    try:
        raise socket.gaierror(-2, "Name or service not known")
    except socket.gaierror as exc:
        err = requests.ConnectionError("Failed to resolve 'celestrak.org'")
        err.__cause__ = exc
        return err


@pytest.fixture
def net(monkeypatch):
    fake = FakeNet()
    monkeypatch.setattr(requests.Session, "get", lambda self, url, **kw: fake(self, url, **kw))
    return fake


@pytest.fixture
def sleeps(monkeypatch):
    calls: list[float] = []
    monkeypatch.setattr(celestrak.time, "sleep", calls.append)
    return calls


@pytest.fixture
def snapdir(tmp_path) -> Path:
    """A small snapshot folder: active.tle = 7 GEO + 9 LEO objects, one debris file."""
    d = tmp_path / "snap"
    d.mkdir()
    leo = _payload("fengyun-1c-debris", 9, seed=6, first_norad=80100)
    active = _payload("geo", 7, seed=5) + leo
    (d / "active.tle").write_bytes(active)
    (d / "c2251.tle").write_bytes(_payload("cosmos-2251-debris", 11, seed=7))
    return d


def _cfg(snapdir: Path | None, **kw) -> TleConfig:
    base = dict(
        groups=GROUPS,
        retries=2,
        backoff_s=0.5,
        snapshot_dir=str(snapdir) if snapdir is not None else None,
        snapshot_files={"geo": "active.tle", "cosmos-2251-debris": "c2251.tle"},
        synthetic_geo_count=30,
        synthetic_debris_count=20,
    )
    base.update(kw)
    return TleConfig(**base)


def _manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())["groups"]


def _check_entries(out: Path, groups=GROUPS) -> dict:
    m = _manifest(out)
    assert set(m) == set(groups)
    for g, e in m.items():
        data = (out / f"{g}.tle").read_bytes()
        assert e["sha256"] == hashlib.sha256(data).hexdigest()
        assert e["records"] == len(parse_tle(data).records)
        assert set(e) == ENTRY_KEYS
        assert (e["fallback_reason"] is None) == (e["source"] in ("celestrak", "cache")), e
        datetime.fromisoformat(e["retrieved_utc"])
    assert not list(out.glob(".*tmp"))  # no temporary files left behind
    return m


# --------------------------------------------------------------------------- success path
def test_success_path(tmp_path, net, sleeps, capsys):
    cfg = _cfg(None)
    out = tmp_path / "out"
    fetch_tle_groups(cfg, out, now=lambda: T0)
    m = _check_entries(out)
    assert [c[0] for c in net.calls] == [group_url(cfg.base_url, g) for g in GROUPS]
    assert net.calls[0][0] == ("https://celestrak.org/NORAD/elements/gp.php?GROUP=geo&FORMAT=tle")
    for _, kw, headers in net.calls:
        assert kw["timeout"] == cfg.timeout_s
        assert headers["User-Agent"] == cfg.user_agent
    for g in GROUPS:
        assert m[g]["source"] == "celestrak"
        assert m[g]["url"] == group_url(cfg.base_url, g)
        assert m[g]["retrieved_utc"] == "2026-01-10T12:00:00+00:00"
        assert m[g]["records"] == 5 and m[g]["rejected"] == []
        assert m[g]["duplicates"] == [] and m[g]["fallback_reason"] is None
        assert (out / f"{g}.tle").read_bytes() == _live(g)  # stored as fetched
    assert sleeps == []
    assert "geo: celestrak (5 records" in capsys.readouterr().out


def test_live_data_with_a_bad_record_is_reported(tmp_path, net, sleeps):
    lines = _live("geo").decode().splitlines()
    lines[4] = lines[4][:68] + str((tle_checksum(lines[4]) + 3) % 10)
    body = "\n".join(lines).encode()
    net.plan = {0: FakeResponse(200, body)}
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(None), out, now=lambda: T0)
    m = _check_entries(out)
    assert m["geo"]["records"] == 4
    assert len(m["geo"]["rejected"]) == 1
    assert m["geo"]["rejected"][0]["line"] == 5
    assert "checksum" in m["geo"]["rejected"][0]["reason"]


# --------------------------------------------------------------------------- offline
def test_dns_failure_falls_back_to_snapshot(tmp_path, net, sleeps, snapdir, capsys):
    net.default = _dns_error()
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir), out, now=lambda: T0)
    m = _check_entries(out)
    assert len(net.calls) == 1  # DNS failure: no retry, later groups skip the network
    assert sleeps == []
    assert m["geo"]["source"] == "snapshot"
    assert m["geo"]["records"] == 7  # GEO-regime cut of active.tle (7 GEO + 9 LEO)
    assert m["geo"]["url"] == (snapdir / "active.tle").as_posix()
    assert all(r.mean_motion_rev_per_day < 1.1 for r in read_tle(out / "geo.tle").records)
    assert m["cosmos-2251-debris"]["source"] == "snapshot"
    assert (out / "cosmos-2251-debris.tle").read_bytes() == (snapdir / "c2251.tle").read_bytes()
    # no snapshot file mapped for iridium-33-debris -> synthetic
    assert m["iridium-33-debris"]["source"] == "synthetic"
    assert m["iridium-33-debris"]["records"] == 20
    # deterministic time: the snapshot's date (the median epoch of its file), not the clock
    median = median_epoch(read_tle(snapdir / "active.tle").records)
    assert m["geo"]["retrieved_utc"] == median.replace(microsecond=0).isoformat()
    assert m["geo"]["retrieved_utc"] < "2024-12-03T00:00:00+00:00"  # not the newest epoch
    # ... and the synthetic catalog's configured epoch
    assert m["iridium-33-debris"]["retrieved_utc"] == "2024-12-03T00:00:00+00:00"
    text = capsys.readouterr().out
    assert "network unavailable" in text and "geo: snapshot (7 records" in text


def test_offline_flag_never_touches_network_and_is_reproducible(tmp_path, net, snapdir):
    cfg = _cfg(snapdir, offline=True)
    a, b = tmp_path / "a", tmp_path / "b"
    fetch_tle_groups(cfg, a, now=lambda: T0)
    fetch_tle_groups(cfg, b, now=lambda: T0 + timedelta(days=3))
    assert net.calls == []
    for name in ["manifest.json"] + [f"{g}.tle" for g in GROUPS]:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert _manifest(a)["geo"]["source"] == "snapshot"


def test_offline_without_snapshot_is_synthetic_and_deterministic(tmp_path, net, sleeps):
    net.default = _dns_error()
    cfg = _cfg(tmp_path / "does-not-exist")
    a, b = tmp_path / "a", tmp_path / "b"
    fetch_tle_groups(cfg, a, now=lambda: T0)
    fetch_tle_groups(cfg, b, now=lambda: T0 + timedelta(hours=5))
    m = _check_entries(a)
    for g in GROUPS:
        e = m[g]
        assert e["source"] == "synthetic" and e["rejected"] == []
        assert e["records"] == (30 if g == "geo" else 20)
        assert e["retrieved_utc"] == "2024-12-03T00:00:00+00:00"
        assert e["url"].startswith(f"synthetic:{g}?seed=424242")
        text = (a / f"{g}.tle").read_text()
        lines = text.splitlines()
        assert len(lines) == 3 * e["records"]
        for s in lines:
            if s[:2] in ("1 ", "2 "):
                assert len(s) == 69 and tle_checksum(s) == int(s[68])
        assert (a / f"{g}.tle").read_bytes() == (b / f"{g}.tle").read_bytes()
    assert (a / "manifest.json").read_bytes() == (b / "manifest.json").read_bytes()
    geo = read_tle(a / "geo.tle").records
    assert all(0.98 < r.mean_motion_rev_per_day < 1.02 for r in geo)
    deb = read_tle(a / "cosmos-2251-debris.tle").records
    assert all(r.mean_motion_rev_per_day > 13 for r in deb)
    assert len({r.norad_id for r in geo + deb}) == len(geo) + len(deb)
    # another seed gives another catalog
    c = tmp_path / "c"
    fetch_tle_groups(_cfg(tmp_path / "nope", offline=True, synthetic_seed=7), c)
    assert (c / "geo.tle").read_bytes() != (a / "geo.tle").read_bytes()


@pytest.mark.skipif(not (SNAPSHOT / "active.tle").is_file(), reason="shared snapshot absent")
def test_default_params_offline_use_shared_snapshot(tmp_path, net):
    cfg = TleConfig(offline=True)  # defaults: snapshot_dir ../shared/data/celestrak-2024-12-03
    out = tmp_path / "out"
    fetch_tle_groups(cfg, out)
    m = _check_entries(out, cfg.groups)
    assert {e["source"] for e in m.values()} == {"snapshot"}
    counts = {g: e["records"] for g, e in m.items()}
    assert counts == {
        "geo": 584,
        "cosmos-2251-debris": 672,
        "fengyun-1c-debris": 1922,
        "iridium-33-debris": 130,
        "cosmos-1408-debris": 13,
    }
    # the default epoch window and de-duplication keep every valid record of the snapshot
    for g, e in m.items():
        assert e["rejected"] == [] and e["duplicates"] == [], g
        assert e["fallback_reason"] == "celestrak: tle.offline is true", g
    # the snapshot's date: the median epoch of active.tle (its newest, TESS, is 2024-12-18)
    assert m["geo"]["retrieved_utc"] == "2024-12-03T11:32:34+00:00"
    assert m["geo"]["url"] == "../shared/data/celestrak-2024-12-03/active.tle"
    assert (out / "fengyun-1c-debris.tle").read_bytes() == (
        SNAPSHOT / "fengyun-1c-debris.tle"
    ).read_bytes()
    assert net.calls == []


# --------------------------------------------------------------------------- 2-hour rule
def test_no_refetch_within_two_hours(tmp_path, net, sleeps, capsys):
    cfg = _cfg(None)
    out = tmp_path / "out"
    fetch_tle_groups(cfg, out, now=lambda: T0)
    assert len(net.calls) == 3
    first = (out / "manifest.json").read_bytes()

    fetch_tle_groups(cfg, out, now=lambda: T0 + timedelta(hours=1, minutes=59))
    assert len(net.calls) == 3  # nothing downloaded
    m = _manifest(out)
    assert {e["source"] for e in m.values()} == {"cache"}
    assert {e["retrieved_utc"] for e in m.values()} == {"2026-01-10T12:00:00+00:00"}
    assert json.loads(first)["groups"]["geo"]["sha256"] == m["geo"]["sha256"]
    assert "geo: cache" in capsys.readouterr().out

    # a cached file that no longer matches its sha256 is fetched again
    (out / "geo.tle").write_bytes(_live("geo", 2))
    fetch_tle_groups(cfg, out, now=lambda: T0 + timedelta(hours=1, minutes=59))
    assert [c[0].split("GROUP=")[1] for c in net.calls[3:]] == ["geo&FORMAT=tle"]
    assert _manifest(out)["geo"]["source"] == "celestrak"

    # after two hours since the original download everything is fetched again
    fetch_tle_groups(cfg, out, now=lambda: T0 + timedelta(hours=2, seconds=1))
    assert len(net.calls) == 3 + 1 + 2  # geo was re-fetched at +1:59, so it is still cached
    m = _manifest(out)
    assert m["geo"]["source"] == "cache"
    assert m["cosmos-2251-debris"]["source"] == "celestrak"
    assert m["cosmos-2251-debris"]["retrieved_utc"] == "2026-01-10T14:00:01+00:00"


def test_offline_flag_ignores_cache(tmp_path, net, snapdir):
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir), out, now=lambda: T0)
    fetch_tle_groups(_cfg(snapdir, offline=True), out, now=lambda: T0 + timedelta(minutes=5))
    assert len(net.calls) == 3
    assert _manifest(out)["geo"]["source"] == "snapshot"


# --------------------------------------------------------------------------- retries
def test_retries_with_exponential_backoff(tmp_path, net, sleeps):
    net.plan = {
        0: requests.ConnectionError("connection reset"),
        1: FakeResponse(503),
    }  # third attempt for geo succeeds
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(None, retries=3, backoff_s=1.5), out, now=lambda: T0)
    assert sleeps == [1.5, 3.0]
    assert len(net.calls) == 3 + 2
    assert {e["source"] for e in _manifest(out).values()} == {"celestrak"}


def test_timeouts_exhaust_retries_then_go_offline(tmp_path, net, sleeps, snapdir):
    net.default = requests.Timeout("read timed out")
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir, retries=3, backoff_s=2.0), out, now=lambda: T0)
    assert sleeps == [2.0, 4.0, 8.0]
    assert len(net.calls) == 4  # only the first group tried; the rest skip the network
    m = _check_entries(out)
    assert m["geo"]["source"] == "snapshot"


def test_http_error_falls_back_for_that_group_only(tmp_path, net, sleeps, snapdir):
    net.plan = {0: FakeResponse(404, b"not found"), 1: FakeResponse(200, b"No GP data found")}
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir), out, now=lambda: T0)
    m = _check_entries(out)
    assert sleeps == []  # 404 is not retried
    assert m["geo"]["source"] == "snapshot"  # HTTP 404
    assert m["cosmos-2251-debris"]["source"] == "snapshot"  # body without any TLE
    assert m["iridium-33-debris"]["source"] == "celestrak"
    assert len(net.calls) == 3


# --------------------------------------------------------------------------- CLI
def test_pipeline_script_runs(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(
        "tle:\n  offline: true\n  snapshot_dir: null\n  groups: [geo, fengyun-1c-debris]\n"
        "  synthetic_geo_count: 12\n  synthetic_debris_count: 8\n"
    )
    out = tmp_path / "tle"
    proc = subprocess.run(
        [sys.executable, "pipeline/fetch_tle.py", "--params", str(params), "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "geo: synthetic (12 records" in proc.stdout
    m = _check_entries(out, ("geo", "fengyun-1c-debris"))
    assert m["fengyun-1c-debris"]["records"] == 8


# --------------------------------------------------------------------------- epoch window
def _ids(path: Path) -> list[int]:
    return [r.norad_id for r in read_tle(path).records]


def test_live_element_set_far_from_the_download_time_is_rejected(tmp_path, net, sleeps):
    lines = _live("geo").decode().splitlines()
    lines[7] = _with_epoch(lines[7], datetime(2055, 6, 1, tzinfo=UTC))  # record 3 (80002)
    lines[13] = _with_epoch(lines[13], datetime(1999, 1, 1, tzinfo=UTC))  # record 5 (80004)
    net.plan = {0: FakeResponse(200, "\n".join(lines).encode())}
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(None), out, now=lambda: T0)
    m = _check_entries(out)
    geo = m["geo"]
    assert geo["source"] == "celestrak" and geo["retrieved_utc"] == "2026-01-10T12:00:00+00:00"
    assert geo["records"] == 3
    assert [r["line"] for r in geo["rejected"]] == [8, 14]
    ahead, old = (r["reason"] for r in geo["rejected"])
    assert "2055-06-01" in ahead and "tle.max_epoch_ahead_days" in ahead
    assert "download time 2026-01-10T12:00:00+00:00" in ahead
    assert "1999-01-01" in old and "tle.max_epoch_age_days" in old
    assert _ids(out / "geo.tle") == [80000, 80001, 80003]  # the file holds only kept records
    # the cached file is reused as it is, with the rejections of its download
    fetch_tle_groups(_cfg(None), out, now=lambda: T0 + timedelta(minutes=10))
    again = _manifest(out)["geo"]
    assert again["source"] == "cache" and again["rejected"] == geo["rejected"]
    assert again["sha256"] == geo["sha256"] and len(net.calls) == 3


def test_snapshot_element_set_far_from_the_snapshot_date_is_rejected(tmp_path, net, snapdir):
    lines = (snapdir / "active.tle").read_text().splitlines()
    lines[4] = _with_epoch(lines[4], datetime(2055, 1, 1, tzinfo=UTC))  # a GEO object
    (snapdir / "active.tle").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir, offline=True), out, now=lambda: T0)
    m = _check_entries(out)
    geo = m["geo"]
    assert geo["source"] == "snapshot" and geo["records"] == 6
    assert geo["retrieved_utc"].startswith("2024-12-0")  # the snapshot's date, not 2055
    assert [r["line"] for r in geo["rejected"]] == [5]
    assert "2055-01-01" in geo["rejected"][0]["reason"]
    assert "snapshot date" in geo["rejected"][0]["reason"]
    assert 80001 not in _ids(out / "geo.tle")


def test_out_of_window_catalog_falls_back(tmp_path, net, snapdir):
    # a live body whose every element set is 100 days old is unusable: snapshot instead
    old = _payload("geo", epoch=T0 - timedelta(days=100))
    net.plan = {0: FakeResponse(200, old)}
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir), out, now=lambda: T0)
    m = _check_entries(out)
    assert m["geo"]["source"] == "snapshot"
    assert "outside the epoch window" in m["geo"]["fallback_reason"]
    assert m["cosmos-2251-debris"]["source"] == "celestrak"


# --------------------------------------------------------------------------- duplicates
def test_duplicate_norad_ids_keep_the_newest_epoch(tmp_path, net, sleeps):
    lines = _live("geo").decode().splitlines()
    rec2, rec4 = lines[3:6], lines[9:12]  # 80001, 80003
    older2 = [rec2[0], _with_epoch(rec2[1], LIVE_EPOCH - timedelta(days=4)), rec2[2]]
    newer4 = [rec4[0], _with_epoch(rec4[1], LIVE_EPOCH + timedelta(hours=1)), rec4[2]]
    body = "\n".join(lines + older2 + newer4).encode()  # lines 16-18 and 19-21
    net.plan = {0: FakeResponse(200, body)}
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(None), out, now=lambda: T0)
    m = _check_entries(out)
    geo = m["geo"]
    assert geo["records"] == 5 and geo["rejected"] == []
    dups = geo["duplicates"]
    assert [(d["norad_id"], d["line"], d["kept_line"]) for d in dups] == [  # text order
        (80003, 10, 19),
        (80001, 16, 4),
    ]
    assert dups[0]["line1"] == rec4[1] and dups[1]["line1"] == older2[1]
    assert datetime.fromisoformat(dups[1]["epoch_utc"]) < LIVE_EPOCH - timedelta(days=3)
    recs = read_tle(out / "geo.tle").records
    assert sorted(r.norad_id for r in recs) == [80000, 80001, 80002, 80003, 80004]
    kept4 = next(r for r in recs if r.norad_id == 80003)
    assert kept4.line1 == newer4[1]


def test_epoch_window_applies_before_deduplication(tmp_path, net, snapdir):
    # the newer copy of a duplicate is dated 2055: the valid older copy must survive
    text = (snapdir / "c2251.tle").read_text().splitlines()
    copy = [text[0], _with_epoch(text[1], datetime(2055, 1, 1, tzinfo=UTC)), text[2]]
    (snapdir / "c2251.tle").write_text("\n".join(text + copy) + "\n")
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir, offline=True), out)
    e = _manifest(out)["cosmos-2251-debris"]
    assert e["records"] == 11 and e["duplicates"] == []
    assert [r["line"] for r in e["rejected"]] == [35]
    first = next(r for r in read_tle(out / "cosmos-2251-debris.tle").records if r.norad_id == 80000)
    assert first.line1 == text[1]


def test_duplicates_in_the_snapshot_are_dropped(tmp_path, net, snapdir):
    lines = (snapdir / "active.tle").read_text().splitlines()
    (snapdir / "active.tle").write_text("\n".join(lines + lines[:3]) + "\n")  # same epoch
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir, offline=True), out)
    geo = _manifest(out)["geo"]
    assert geo["records"] == 7
    assert [(d["norad_id"], d["line"], d["kept_line"]) for d in geo["duplicates"]] == [
        (80000, 49, 1)
    ]
    ids = _ids(out / "geo.tle")
    assert len(ids) == len(set(ids)) == 7


# --------------------------------------------------------------------------- fallback reasons
def test_fallback_reason_dns_failure_and_missing_snapshot_file(tmp_path, net, sleeps, snapdir):
    net.default = _dns_error()
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir), out, now=lambda: T0)
    m = _check_entries(out)
    geo = m["geo"]["fallback_reason"]
    assert geo.startswith("celestrak: network unavailable") and "cannot resolve host" in geo
    c2251 = m["cosmos-2251-debris"]["fallback_reason"]
    assert c2251.startswith("celestrak: network unavailable") and "while fetching geo" in c2251
    irid = m["iridium-33-debris"]["fallback_reason"]
    assert irid.startswith("celestrak: network unavailable")
    assert "; snapshot: no file mapped for iridium-33-debris in tle.snapshot_files" in irid


def test_fallback_reason_offline_flag_and_missing_snapshot(tmp_path, net):
    cfg = _cfg(tmp_path / "nope", offline=True)
    out = tmp_path / "out"
    fetch_tle_groups(cfg, out)
    m = _check_entries(out)
    reason = m["geo"]["fallback_reason"]
    missing = (tmp_path / "nope" / "active.tle").as_posix()
    assert reason == f"celestrak: tle.offline is true; snapshot: file {missing} not found"
    cfg = _cfg(None, offline=True)
    fetch_tle_groups(cfg, out)
    reason = _manifest(out)["geo"]["fallback_reason"]
    assert reason == "celestrak: tle.offline is true; snapshot: no tle.snapshot_dir configured"


def test_fallback_reason_http_status_bad_body_and_timeout(tmp_path, net, sleeps, snapdir):
    net.plan = {0: FakeResponse(404, b"not found"), 1: FakeResponse(200, b"No GP data found")}
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir), out, now=lambda: T0)
    m = _check_entries(out)
    assert m["geo"]["fallback_reason"].startswith("celestrak: download failed: HTTP 404 for ")
    bad = m["cosmos-2251-debris"]["fallback_reason"]
    assert bad.startswith("celestrak: no usable TLE in the response: ")
    assert "No GP data found" in bad
    assert m["iridium-33-debris"]["fallback_reason"] is None  # downloaded

    net.plan, net.default = {}, requests.Timeout("read timed out")
    out = tmp_path / "out2"
    fetch_tle_groups(_cfg(snapdir, retries=1), out, now=lambda: T0)
    reason = _manifest(out)["geo"]["fallback_reason"]
    assert reason.startswith("celestrak: network unavailable") and "read timed out" in reason


def test_fallback_reason_unusable_snapshot_file(tmp_path, net, snapdir):
    (snapdir / "c2251.tle").write_text("<html>502</html>\n")
    out = tmp_path / "out"
    fetch_tle_groups(_cfg(snapdir, offline=True), out)
    m = _check_entries(out)
    e = m["cosmos-2251-debris"]
    assert e["source"] == "synthetic"
    assert "; snapshot: " in e["fallback_reason"] and "no valid TLE record" in e["fallback_reason"]


def test_epoch_window_config_keys():
    cfg = TleConfig()
    assert cfg.max_epoch_age_days == 60.0 and cfg.max_epoch_ahead_days == 30.0
    with pytest.raises(ValueError, match="max_epoch_age_days"):
        TleConfig(max_epoch_age_days=0)
    with pytest.raises(ValueError, match="max_epoch_ahead_days"):
        TleConfig(max_epoch_ahead_days=-1)
    assert TleConfig(max_epoch_ahead_days=0).max_epoch_ahead_days == 0.0


def test_fallback_reasons_are_reproducible_text():
    # object addresses in exception texts change every run: they must not reach the manifest
    msg = 'Caused by NameResolutionError("<urllib3.connection.HTTPSConnection object at '
    msg += "0x7f3a2b1c9d50>: Failed to resolve 'celestrak.org'\")\n  (retry 3)"
    text = celestrak._reason(requests.ConnectionError(msg))
    assert "0x" not in text and "\n" not in text
    assert "<urllib3.connection.HTTPSConnection>: Failed to resolve 'celestrak.org'" in text
    assert len(celestrak._reason("x" * 1000)) == 400
