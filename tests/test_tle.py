"""TLE parsing, validation, GEO classifier and SGP4 -> GCRS propagation (offline)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import astropy.units as u
import numpy as np
import pytest
from astropy.coordinates import GCRS, TEME, CartesianDifferential, CartesianRepresentation
from astropy.time import Time
from astropy.utils import iers

import satavoid.config
from satavoid.astro.celestrak import synthetic_tle
from satavoid.astro.tle import (
    TleError,
    deduplicate,
    epoch_window,
    format_tle,
    geo_mask,
    median_epoch,
    parse_tle,
    propagate_gcrs,
    propagate_teme,
    read_tle,
    teme_to_gcrs,
    teme_to_gcrs_matrices,
    tle_checksum,
)

SNAPSHOT = Path(satavoid.config.REPO_ROOT).parent / "shared" / "data" / "celestrak-2024-12-03"
needs_snapshot = pytest.mark.skipif(
    not (SNAPSHOT / "active.tle").is_file(), reason=f"snapshot {SNAPSHOT} not available"
)
EPOCH = datetime(2024, 12, 3, tzinfo=UTC)


@pytest.fixture(autouse=True)
def _no_iers_download():
    # No network in tests: astropy uses its bundled IERS tables.
    with iers.conf.set_temp("auto_download", False):
        yield


def _synthetic_text(group: str = "geo", count: int = 3, seed: int = 1) -> str:
    return synthetic_tle(group, count, seed, epoch_utc=EPOCH).decode()


def _fix_checksum(line: str) -> str:
    return line[:68] + str(tle_checksum(line))


def _with_epoch(line1: str, when: datetime) -> str:
    """line1 with its epoch field (columns 19-32) set to `when`, checksum fixed."""
    start = datetime(when.year, 1, 1, tzinfo=UTC)
    doy = 1.0 + (when - start).total_seconds() / 86400.0
    return _fix_checksum(line1[:18] + f"{when.year % 100:02d}{doy:012.8f}" + line1[32:])


def _write(tmp_path: Path, lines: list[str], name: str = "x.tle") -> Path:
    p = tmp_path / name
    p.write_text("".join(s + "\n" for s in lines))
    return p


# --------------------------------------------------------------------------- real snapshot
@needs_snapshot
def test_snapshot_active_all_parse_and_geo_count():
    res = read_tle(SNAPSHOT / "active.tle", "active")
    assert len(res.records) == 10565
    assert res.rejected == []
    assert len({r.norad_id for r in res.records}) == 10565
    n_geo = int(geo_mask(res.records).sum())
    # Measured 584 with the default bounds (mean motion 0.9..1.1 rev/day, e < 0.1, any i).
    assert 580 <= n_geo <= 590, n_geo
    strict = geo_mask(
        res.records,
        mean_motion_rev_per_day=(0.99, 1.01),
        max_eccentricity=0.01,
        max_inclination_deg=15.0,
    )
    assert 540 <= int(strict.sum()) <= 552  # measured 546: strictly geostationary
    iss = next(r for r in res.records if r.norad_id == 25544)
    assert iss.name == "ISS (ZARYA)"
    assert iss.epoch.tzinfo is not None and iss.epoch.year == 2024


@needs_snapshot
@pytest.mark.parametrize(
    "fname,count",
    [
        ("cosmos-2251-debris.tle", 672),
        ("fengyun-1c-debris.tle", 1922),
        ("iridium-33-debris.tle", 130),
        ("cosmos-1408-debris.tle", 13),
    ],
)
def test_snapshot_debris_parse(fname, count):
    res = read_tle(SNAPSHOT / fname)
    assert len(res.records) == count
    assert res.rejected == []
    assert not geo_mask(res.records).any()


@needs_snapshot
def test_snapshot_geo_states():
    res = read_tle(SNAPSHOT / "active.tle")
    strict = geo_mask(
        res.records,
        mean_motion_rev_per_day=(0.999, 1.006),
        max_eccentricity=0.001,
        max_inclination_deg=1.0,
    )
    geo = [r for r, k in zip(res.records, strict) if k]
    assert len(geo) > 300
    r, v = propagate_gcrs(geo, "2024-12-03T12:00:00")
    rn = np.linalg.norm(r, axis=1)
    vn = np.linalg.norm(v, axis=1)
    assert np.all(np.abs(rn - 42_164e3) < 150e3)
    assert np.all(np.abs(vn - 3_074.7) < 15.0)
    assert abs(np.median(rn) - 42_164e3) < 10e3
    assert np.all(np.abs(r[:, 2]) < 42_164e3 * np.sin(np.radians(1.5)))


# --------------------------------------------------------------------------- corruptions
def test_checksum_of_synthetic_lines_and_known_line():
    line = "1 00900U 64063C   24338.59194237  .00001595  00000+0  16409-2 0  9999"
    assert tle_checksum(line) == 9
    for s in _synthetic_text(count=20).splitlines():
        if s[:2] in ("1 ", "2 "):
            assert tle_checksum(s) == int(s[68])


def test_bad_checksum_reported_and_skipped(tmp_path):
    lines = _synthetic_text(count=3).splitlines()
    bad = lines[4][:68] + str((int(lines[4][68]) + 1) % 10)  # record 2, line 1
    lines[4] = bad
    res = read_tle(_write(tmp_path, lines), "g")
    assert [r.norad_id for r in res.records] == [80000, 80002]
    assert len(res.rejected) == 1
    rej = res.rejected[0]
    assert (rej.group, rej.line) == ("g", 5)
    assert "checksum" in rej.reason and "line 1" in rej.reason


def test_truncated_line_reported(tmp_path):
    lines = _synthetic_text(count=3).splitlines()
    lines[5] = lines[5][:40]  # record 2, line 2
    res = read_tle(_write(tmp_path, lines))
    assert len(res.records) == 2
    assert [(r.line, r.reason) for r in res.rejected] == [
        (6, "line 2 has length 40, expected 69 (truncated)")
    ]


def test_wrong_line_order_reported(tmp_path):
    lines = _synthetic_text(count=3).splitlines()
    lines[4], lines[5] = lines[5], lines[4]  # record 2: line 2 before line 1
    res = read_tle(_write(tmp_path, lines))
    assert [r.norad_id for r in res.records] == [80000, 80002]
    assert len(res.rejected) == 1
    assert res.rejected[0].line == 5
    assert "wrong line order" in res.rejected[0].reason


def test_empty_file_raises(tmp_path):
    p = tmp_path / "empty.tle"
    p.write_text("")
    with pytest.raises(TleError, match="empty"):
        read_tle(p)
    p.write_text("\n\n  \n")
    with pytest.raises(TleError, match="empty"):
        read_tle(p)


def test_all_records_bad_raises_with_reasons(tmp_path):
    lines = _synthetic_text(count=2).splitlines()
    lines = [s[:50] if s[:2] in ("1 ", "2 ") else s for s in lines]
    with pytest.raises(TleError, match="all 2 record") as info:
        read_tle(_write(tmp_path, lines))
    assert len(info.value.rejected) == 2
    with pytest.raises(TleError):
        parse_tle("No GP data found\n", "geo")


def test_field_and_catalog_checks(tmp_path):
    base = _synthetic_text(count=1).splitlines()
    name, l1, l2 = base

    def reason(new_l1: str, new_l2: str) -> str:
        with pytest.raises(TleError) as info:
            parse_tle("\n".join([name, new_l1, new_l2]))
        return info.value.rejected[0].reason

    assert "catalog number mismatch" in reason(l1, _fix_checksum(l2[:2] + "80001" + l2[7:]))
    assert "inclination" in reason(l1, _fix_checksum(l2[:8] + "190.0000" + l2[16:]))
    assert "mean motion" in reason(l1, _fix_checksum(l2[:52] + " 0.00000000" + l2[63:]))
    assert "not a number" in reason(l1, _fix_checksum(l2[:17] + "  abc.de" + l2[25:]))
    assert "eccentricity" in reason(l1, _fix_checksum(l2[:26] + "12x4567" + l2[33:]))
    assert "epoch day" in reason(_fix_checksum(l1[:20] + "400.00000000" + l1[32:]), l2)
    # the untouched record is fine
    assert len(parse_tle("\n".join(base))) == 1


def test_two_line_and_mixed_formats_and_stray_lines():
    lines = _synthetic_text(count=3).splitlines()
    two = [lines[1], lines[2], lines[4], lines[5]]
    res = parse_tle("\r\n".join(two))
    assert [r.name for r in res.records] == ["80000", "80001"]
    assert res.records[0].line0 is None
    mixed = lines[:3] + [lines[4], lines[5]] + ["0 " + lines[6].strip()] + lines[7:] + ["ORPHAN"]
    res = parse_tle("\n".join(mixed), "m")
    assert [r.name for r in res.records] == ["SYNTH GEO 0001", "80001", "SYNTH GEO 0003"]
    assert [(r.line, "not followed" in r.reason) for r in res.rejected] == [(9, True)]
    assert [r.line_number for r in res.records] == [1, 4, 6]


def test_format_round_trip():
    text = _synthetic_text(count=5)
    res = parse_tle(text)
    assert format_tle(res.records) == text


def test_geo_classifier_on_synthetic():
    geo = parse_tle(_synthetic_text("geo", 50)).records
    deb = parse_tle(_synthetic_text("fengyun-1c-debris", 50)).records
    assert geo_mask(geo).all()
    assert not geo_mask(deb).any()
    rec = geo[0]
    assert 0.99 < rec.mean_motion_rev_per_day < 1.01 and rec.eccentricity < 0.01
    assert not geo_mask([rec], max_inclination_deg=rec.inclination_deg / 2).any()


# --------------------------------------------------------------------------- propagation
def test_geo_state_magnitudes():
    rec = parse_tle(_synthetic_text("geo", 1)).records[0]  # station-kept, i < 0.1 deg
    r, v = propagate_gcrs([rec], rec.epoch)
    assert r.shape == (1, 3) and v.shape == (1, 3)
    assert abs(np.linalg.norm(r[0]) - 42_164e3) < 60e3
    assert abs(np.linalg.norm(v[0]) - 3_074.7) < 5.0
    times = Time("2024-12-03T00:00:00", scale="utc") + np.arange(0, 24, 6) * u.hour
    r, v = propagate_gcrs([rec, rec], times)
    assert r.shape == (2, 4, 3) and v.shape == (2, 4, 3)
    assert np.all(np.abs(np.linalg.norm(r, axis=-1) - 42_164e3) < 60e3)
    # a sidereal-rate orbit turns ~90 deg in 6 h
    c = np.dot(r[0, 0], r[0, 1]) / np.linalg.norm(r[0, 0]) / np.linalg.norm(r[0, 1])
    assert abs(np.degrees(np.arccos(c)) - 90.2) < 1.0


def test_vectorised_sgp4_matches_single_satrec():
    recs = parse_tle(_synthetic_text("geo", 4) + _synthetic_text("iridium-33-debris", 4)).records
    t = Time(["2024-12-03T01:00:00", "2024-12-04T07:30:00"], scale="utc")
    r, v, err = propagate_teme(recs, t)
    assert r.shape == (8, 2, 3) and (err == 0).all()
    for i, rec in enumerate(recs):
        for j in range(2):
            e, rr, vv = rec.satrec.sgp4(t[j].jd1, t[j].jd2)
            assert e == 0
            np.testing.assert_allclose(r[i, j], np.array(rr) * 1e3, rtol=0, atol=1e-6)
            np.testing.assert_allclose(v[i, j], np.array(vv) * 1e3, rtol=0, atol=1e-9)


def test_teme_to_gcrs_matches_astropy_to_mm():
    recs = parse_tle(_synthetic_text("geo", 3) + _synthetic_text("cosmos-2251-debris", 3)).records
    t = Time(["2024-12-03T00:00:00", "2024-12-03T05:17:00", "2025-03-01T12:00:00"], scale="utc")
    r_teme, v_teme, _ = propagate_teme(recs, t)
    r_g, v_g = propagate_gcrs(recs, t)
    for j in range(len(t)):
        rep = CartesianRepresentation(r_teme[:, j].T * u.m).with_differentials(
            CartesianDifferential(v_teme[:, j].T * u.m / u.s)
        )
        ref = TEME(rep, obstime=t[j]).transform_to(GCRS(obstime=t[j]))
        r_ref = ref.cartesian.xyz.to_value(u.m).T
        v_ref = ref.velocity.d_xyz.to_value(u.m / u.s).T
        assert np.max(np.abs(r_g[:, j] - r_ref)) < 1e-3  # 1 mm
        assert np.max(np.abs(v_g[:, j] - v_ref)) < 1e-6  # 1 um/s
    # the conversion is not the identity: TEME and GCRS differ by ~0.35 deg in 2024
    rot = teme_to_gcrs_matrices(t[:1])[0, :3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    angle_deg = np.degrees(np.arccos((np.trace(rot) - 1.0) / 2.0))
    assert 0.3 < angle_deg < 0.4, angle_deg  # precession J2000 -> 2024.9: ~0.35 deg
    # scalar-time helper
    r1, v1 = teme_to_gcrs(r_teme[:, 0], v_teme[:, 0], t[0])
    np.testing.assert_allclose(r1, r_g[:, 0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(v1, v_g[:, 0], rtol=0, atol=1e-9)


# --------------------------------------------------------------------------- name lines
@pytest.mark.parametrize(
    "garbage",
    [
        "  16409-2 0  9999",  # a fragment of a wrapped element line: no letter
        "<html><body>502 Bad Gateway</body></html>",  # markup characters
        "\x00\x17\x9c binary \x07",  # control characters
        "caf\u00e9 \ufffd\ufffd",  # non-ASCII (e.g. undecodable bytes)
        "100900U 64063C   24338.59194237  .00001595  00000+0  16409-2 0  9999",  # lost space
        "THIS LINE IS MUCH TOO LONG FOR A NAME",  # 37 > 24 characters
        "0 ",  # "0 " prefix with nothing after it
    ],
)
def test_garbage_line_is_not_taken_as_the_name_of_a_two_line_set(garbage):
    lines = _synthetic_text(count=3).splitlines()
    text = "\n".join(lines[:3] + [garbage] + lines[4:6] + lines[6:9])
    res = parse_tle(text, "g")
    assert [r.norad_id for r in res.records] == [80000, 80001, 80002]
    two = res.records[1]
    assert two.name == "80001" and two.line0 is None  # a bare 2-line set, no name
    assert two.line_number == 5
    assert [r.name for r in (res.records[0], res.records[2])] == [
        "SYNTH GEO 0001",
        "SYNTH GEO 0003",
    ]
    assert len(res.rejected) == 1
    rej = res.rejected[0]
    assert rej.line == 4 and "not a name line" in rej.reason


@pytest.mark.parametrize(
    "name_line,name",
    [
        ("2021-091B               ", "2021-091B"),  # digits first, as CelesTrak has
        ("CELESTIS-02 & TAURUS R/B", "CELESTIS-02 & TAURUS R/B"),  # 24 characters
        ("0 ISS (ZARYA)", "ISS (ZARYA)"),  # 3LE "0 " prefix
        ("0 CELESTIS-02 & TAURUS R/B", "CELESTIS-02 & TAURUS R/B"),  # 24 after the prefix
        ("Tiangong [+]", "Tiangong [+]"),  # lower case and brackets
    ],
)
def test_valid_name_lines_are_kept(name_line, name):
    _, l1, l2 = _synthetic_text(count=1).splitlines()
    res = parse_tle("\n".join([name_line, l1, l2]))
    assert res.rejected == []
    assert res.records[0].name == name and res.records[0].line0 == name_line


@needs_snapshot
def test_snapshot_names_all_pass_the_name_rule():
    for path in sorted(SNAPSHOT.glob("*.tle")):
        res = read_tle(path)
        assert res.rejected == [], path
        assert all(r.line0 is not None for r in res.records), path


# --------------------------------------------------------------------------- epochs
def test_epoch_window_rejects_far_epochs_with_reasons():
    lines = _synthetic_text(count=4).splitlines()  # epochs within 2 days before EPOCH
    lines[4] = _with_epoch(lines[4], datetime(2055, 6, 1, tzinfo=UTC))
    lines[10] = _with_epoch(lines[10], datetime(1999, 3, 1, tzinfo=UTC))
    res = parse_tle("\n".join(lines), "g")
    assert len(res.records) == 4  # the parser itself does not judge epochs
    ref = EPOCH + timedelta(hours=6)
    kept, rejected = epoch_window(
        res.records, ref, max_age_days=30.0, max_ahead_days=10.0, group="g", what="download time"
    )
    assert [r.norad_id for r in kept] == [80000, 80002]
    assert [(r.group, r.line) for r in rejected] == [("g", 5), ("g", 11)]
    assert "2055-06-01" in rejected[0].reason and "max_epoch_ahead_days" in rejected[0].reason
    assert "after the download time" in rejected[0].reason
    assert "1999-03-01" in rejected[1].reason and "max_epoch_age_days" in rejected[1].reason
    # the bounds are inclusive and in days
    k, r = epoch_window(
        res.records[:1], EPOCH + timedelta(days=2), max_age_days=2.0, max_ahead_days=0.0
    )
    assert len(k) == 1 and r == []
    k, r = epoch_window(
        res.records[:1], EPOCH + timedelta(days=2, seconds=1), max_age_days=2.0, max_ahead_days=0.0
    )
    assert k == [] and len(r) == 1
    k, r = epoch_window(
        res.records[:1], EPOCH - timedelta(hours=1), max_age_days=1.0, max_ahead_days=1.0 / 48.0
    )
    assert k == [] and "ahead" in r[0].reason


def test_median_epoch_ignores_a_single_outlier():
    lines = _synthetic_text(count=5).splitlines()
    lines[4] = _with_epoch(lines[4], datetime(2055, 6, 1, tzinfo=UTC))
    recs = parse_tle("\n".join(lines)).records
    med = median_epoch(recs)
    assert abs((med - EPOCH).total_seconds()) < 2 * 86400
    assert med in [r.epoch for r in recs]  # a record's epoch (lower median), not an average
    with pytest.raises(ValueError, match="no record"):
        median_epoch([])


def test_deduplicate_keeps_the_newest_epoch():
    lines = _synthetic_text(count=3).splitlines()
    a = lines[3:6]  # 80001
    older = [a[0], _with_epoch(a[1], EPOCH - timedelta(days=5)), a[2]]
    newer = [a[0], _with_epoch(a[1], EPOCH + timedelta(hours=1)), a[2]]
    text = "\n".join(older + lines[:3] + newer + a + lines[6:9])
    res = parse_tle(text, "g")
    assert [r.norad_id for r in res.records] == [80001, 80000, 80001, 80001, 80002]
    kept, dropped = deduplicate(res.records, group="g")
    assert [r.norad_id for r in kept] == [80000, 80001, 80002]
    assert kept[1].line_number == 7 and kept[1].epoch == res.records[2].epoch  # the newest
    assert [(d.norad_id, d.line, d.kept_line) for d in dropped] == [(80001, 1, 7), (80001, 10, 7)]
    assert dropped[0].epoch == res.records[0].epoch
    entry = dropped[0].to_dict()
    assert entry["norad_id"] == 80001 and entry["line"] == 1 and entry["kept_line"] == 7
    assert entry["line1"] == older[1]
    datetime.fromisoformat(entry["epoch_utc"])
    # the same record object listed twice is kept once
    kept, dropped = deduplicate(res.records[1:2] * 2)
    assert len(kept) == 1 and len(dropped) == 1
    # equal epochs: the first one in the file is kept
    kept, dropped = deduplicate(parse_tle("\n".join(a + a)).records)
    assert len(kept) == 1 and kept[0].line_number == 1 and dropped[0].line == 4


@needs_snapshot
def test_snapshot_epoch_spread_fits_the_default_window():
    # Measured on celestrak-2024-12-03: at most 28.3 days before a file's median epoch
    # (debris groups) and at most 15.0 days after it (TESS in active.tle).
    from satavoid.config import TleConfig

    cfg = TleConfig()
    for path in sorted(SNAPSHOT.glob("*.tle")):
        recs = read_tle(path).records
        kept, rejected = epoch_window(
            recs,
            median_epoch(recs),
            max_age_days=cfg.max_epoch_age_days,
            max_ahead_days=cfg.max_epoch_ahead_days,
        )
        assert rejected == [] and len(kept) == len(recs), path
        assert deduplicate(recs)[1] == [], path
    # a tighter window does cut the real outlier
    recs = read_tle(SNAPSHOT / "active.tle").records
    _, rejected = epoch_window(recs, median_epoch(recs), max_age_days=60.0, max_ahead_days=10.0)
    tess = next(r for r in recs if r.norad_id == 43435)
    assert [r.line for r in rejected] == [tess.line_number + 1]


# --------------------------------------------------------------------------- GeoCatalog
def test_geo_catalog_reference_epoch_ignores_a_far_future_record(tmp_path):
    from satavoid.scenario.tle_source import GeoCatalog, load_geo_catalog
    from tests.conftest import make_params

    lines = _synthetic_text("geo", 40, seed=3).splitlines()
    good = parse_tle("\n".join(lines)).records
    lines[4] = _with_epoch(lines[4], datetime(2055, 6, 1, tzinfo=UTC))
    recs = parse_tle("\n".join(lines)).records
    p = make_params()
    cat = GeoCatalog(recs, p.scenario.background_range_m)
    assert cat.reference_epoch == max(r.epoch for r in good).replace(tzinfo=None)
    assert cat.reference_epoch.year == 2024
    assert 80001 not in cat.norad and len(cat.records) == 39
    ep = cat.epoch(np.random.default_rng(0))
    assert EPOCH.replace(tzinfo=None) <= ep < EPOCH.replace(tzinfo=None) + timedelta(days=1)
    # valid catalogs are unchanged: the reference is the newest epoch
    ok = GeoCatalog(good, p.scenario.background_range_m)
    assert len(ok.records) == 40 and ok.reference_epoch == EPOCH.replace(tzinfo=None)
    # a duplicated object is kept once
    dup = GeoCatalog(good + good[:3], p.scenario.background_range_m)
    assert len(dup.records) == 40 and len(set(dup.norad)) == 40

    # load_geo_catalog resolves tle.out_dir against the params' root, not the cwd
    tle_dir = tmp_path / "data" / "raw" / "tle"
    tle_dir.mkdir(parents=True)
    (tle_dir / "geo.tle").write_text("\n".join(lines) + "\n")
    loaded = load_geo_catalog(p.with_root(tmp_path))
    assert loaded.reference_epoch == cat.reference_epoch and len(loaded.records) == 39
