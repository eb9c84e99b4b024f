"""`scenario.source: tle`: the agent at a real GEO slot, real GEO neighbours as background.

The catalog is the `geo` group written by the fetch_tle stage (data/raw/tle/geo.tle),
filtered to the GEO regime. At each draw the agent is a randomly chosen GEO object, all GEO
objects are propagated by SGP4 to the episode epoch (TEME -> GCRS), and the neighbours
inside scenario.background_range_m become background debris (nearest first). Threats are
still injected by the generator.

The catalog is screened like the fetch_tle stage screens it (defence in depth, for a
geo.tle written by hand or by an older fetch): element sets whose epoch is more than
tle.max_epoch_age_days before or tle.max_epoch_ahead_days after the catalog's median
epoch are left out (logged), and one element set per NORAD id is kept (the newest). The
reference epoch is the newest epoch left, so one element set dated 2055 cannot move every
episode to 2055.
"""

from __future__ import annotations

import logging
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from satavoid.astro.tle import (
    deduplicate,
    epoch_window,
    geo_mask,
    median_epoch,
    propagate_gcrs,
    read_tle,
)
from satavoid.config import Params, TleConfig

log = logging.getLogger(__name__)
_TLE_DEFAULTS = TleConfig()


class GeoCatalog:
    def __init__(self, records, background_range_m: tuple[float, float],
                 slot_max_inclination_deg: float = 5.0, *,
                 max_epoch_age_days: float = _TLE_DEFAULTS.max_epoch_age_days,
                 max_epoch_ahead_days: float = _TLE_DEFAULTS.max_epoch_ahead_days):
        records = list(records)
        if not records:
            raise ValueError("the GEO catalog is empty: no GEO-regime record in the TLE data")
        kept, self.rejected = epoch_window(
            records, median_epoch(records), max_age_days=max_epoch_age_days,
            max_ahead_days=max_epoch_ahead_days, group="geo",
            what="median epoch of the catalog", age_key="tle.max_epoch_age_days",
            ahead_key="tle.max_epoch_ahead_days")
        for rej in self.rejected:
            log.warning("GEO catalog: element set left out: %s", rej)
        kept, self.duplicates = deduplicate(kept, "geo")
        for dup in self.duplicates:
            log.warning("GEO catalog: NORAD %d at line %d left out: a newer element set is at "
                        "line %d", dup.norad_id, dup.line, dup.kept_line)
        self.records = kept
        # the agent holds a geostationary slot: only near-equatorial objects qualify
        self.slot_ok = np.array([r.inclination_deg <= slot_max_inclination_deg
                                 and 0.99 <= r.mean_motion_rev_per_day <= 1.01
                                 for r in self.records])
        if not self.slot_ok.any():
            raise ValueError("no geostationary object in the catalog to host the agent")
        self.norad = np.array([r.norad_id for r in self.records], dtype=np.int64)
        self.range_m = background_range_m
        self.reference_epoch = max(r.epoch for r in self.records).replace(tzinfo=None)

    def epoch(self, rng: np.random.Generator) -> datetime:
        """Episode epochs within a day after the newest element set (SGP4 stays accurate)."""
        return self.reference_epoch.replace(microsecond=0) + timedelta(
            seconds=int(rng.uniform(0, 86400.0)))

    def draw(self, rng: np.random.Generator, epoch: datetime, max_background: int):
        t = epoch.replace(tzinfo=UTC)
        r, v = propagate_gcrs(self.records, t)
        ok = np.isfinite(r).all(axis=1)
        idx = np.nonzero(ok & self.slot_ok)[0]
        if not len(idx):
            raise ValueError(f"SGP4 failed for every GEO object at {epoch}")
        a = int(idx[rng.integers(len(idx))])
        d = np.linalg.norm(r - r[a], axis=1)
        near = np.nonzero(ok & (d >= self.range_m[0]) & (d <= self.range_m[1]))[0]
        near = near[np.argsort(d[near], kind="stable")][:max(max_background, 0)]
        lon = math.degrees(math.atan2(r[a, 1], r[a, 0]))
        return r[a], v[a], lon, r[near], v[near], self.norad[near]


def load_geo_catalog(params: Params, tle_dir: str | Path | None = None) -> GeoCatalog:
    """The GEO catalog from `tle_dir` (default tle.out_dir, taken from the params' root)."""
    path = params.path(tle_dir or params.tle.out_dir) / "geo.tle"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run `dvc repro fetch_tle` first "
                                "(scenario.source: tle needs the GEO catalog)")
    res = read_tle(path, "geo")
    t = params.tle
    mask = geo_mask(res.records, mean_motion_rev_per_day=t.geo_mean_motion_rev_per_day,
                    max_eccentricity=t.geo_max_eccentricity,
                    max_inclination_deg=t.geo_max_inclination_deg)
    recs = [r for r, m in zip(res.records, mask) if m]
    return GeoCatalog(recs, params.scenario.background_range_m,
                      max_epoch_age_days=t.max_epoch_age_days,
                      max_epoch_ahead_days=t.max_epoch_ahead_days)
