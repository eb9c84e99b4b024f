"""Sun and Moon geocentric positions: astropy once per episode on a coarse grid, then
cubic Hermite interpolation (positions and velocities at the nodes) inside the step loop.

Never call astropy in the step loop: one `get_body_barycentric_posvel` costs ~0.5 ms.
For the `builtin` ephemeris the table calls the ERFA routines astropy's builtin ephemeris
is made of directly (one `epv00` for the Earth instead of three, no representation
objects): the same floating-point operations in the same order, so the table is
bit-identical to `get_body_barycentric_posvel` (tested over many epochs) at a tenth of the
cost, which matters because every training reset draws a scenario at a fresh epoch.
The table layout, shape (K, 12), is [sun_r(3), sun_v(3), moon_r(3), moon_v(3)] in m, m/s,
at elapsed times k * grid_s from the episode epoch.
"""

from __future__ import annotations

from functools import lru_cache

import erfa
import numpy as np
from astropy import units as u
from astropy.coordinates import get_body_barycentric_posvel, solar_system_ephemeris
from astropy.coordinates.builtin_frames.utils import get_jd12
from astropy.time import Time

TABLE_WIDTH = 12
_AU_M = u.au.to(u.m)
_AU_PER_DAY_MPS = (u.au / u.day).to(u.m / u.s)  # the scale astropy's .to_value applies


def _builtin_states(times: Time) -> np.ndarray:
    """`builtin` ephemeris, the ERFA calls of astropy's `_get_body_barycentric_posvel`."""
    jd1, jd2 = get_jd12(times, "tdb")
    earth_helio, earth_bary = erfa.epv00(jd1, jd2)
    sun_bary = erfa.pvmpv(earth_bary, earth_helio)
    moon_bary = erfa.pvppv(erfa.moon98(jd1, jd2), earth_bary)
    out = np.empty((len(times), TABLE_WIDTH))
    out[:, 0:3] = (sun_bary["p"] - earth_bary["p"]) * _AU_M
    out[:, 3:6] = (sun_bary["v"] - earth_bary["v"]) * _AU_PER_DAY_MPS
    out[:, 6:9] = (moon_bary["p"] - earth_bary["p"]) * _AU_M
    out[:, 9:12] = (moon_bary["v"] - earth_bary["v"]) * _AU_PER_DAY_MPS
    return out


def body_states_gcrs(times: Time, ephemeris: str = "builtin") -> np.ndarray:
    """Geocentric Sun and Moon states at `times` (shape (n, 12), SI).

    `builtin`: ERFA directly (bit-identical to astropy's); any other ephemeris (a JPL kernel
    name astropy knows) goes through `get_body_barycentric_posvel`."""
    times = Time(times, scale="utc") if not isinstance(times, Time) else times
    times = times.reshape(-1) if times.shape else times.reshape((1,))
    if ephemeris == "builtin":
        return _builtin_states(times)
    with solar_system_ephemeris.set(ephemeris):
        er, ev = get_body_barycentric_posvel("earth", times)
        sr, sv = get_body_barycentric_posvel("sun", times)
        mr, mv = get_body_barycentric_posvel("moon", times)
    out = np.empty((len(times), TABLE_WIDTH))
    out[:, 0:3] = (sr - er).xyz.to_value(u.m).T
    out[:, 3:6] = (sv - ev).xyz.to_value(u.m / u.s).T
    out[:, 6:9] = (mr - er).xyz.to_value(u.m).T
    out[:, 9:12] = (mv - ev).xyz.to_value(u.m / u.s).T
    return out


@lru_cache(maxsize=256)
def _cached_table(epoch_isot: str, duration_s: float, grid_s: float, ephemeris: str) -> np.ndarray:
    n = int(np.ceil(duration_s / grid_s)) + 2
    epoch = Time(epoch_isot, format="isot", scale="utc")
    times = epoch + (np.arange(n) * grid_s) * u.s
    table = body_states_gcrs(times, ephemeris)
    table.setflags(write=False)
    return table


def ephemeris_table(
    epoch_isot: str, duration_s: float, grid_s: float = 1800.0, ephemeris: str = "builtin"
) -> np.ndarray:
    """Node table covering [0, duration_s] of elapsed time (plus one node of margin)."""
    if duration_s < 0 or not np.isfinite(duration_s):
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s}")
    return _cached_table(str(epoch_isot), float(duration_s), float(grid_s), str(ephemeris))
