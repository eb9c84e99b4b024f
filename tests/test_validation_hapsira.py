"""Validation of the physics core against independent references.

1. hapsira's Cowell propagation (DOP853, rtol 1e-12) with hapsira's own perturbation functions
   (`J2_perturbation`, `third_body`) and Sun/Moon positions interpolated from direct astropy
   `get_body_barycentric` calls on a fine grid (not from our ephemeris module), in km and km/s
   as hapsira's core expects, with the constants of `satavoid.astro.constants`.
2. scipy DOP853 (rtol 1e-13) of OUR force model (`dynamics.acceleration`), integrated node
   interval by node interval (the Hermite ephemeris is only C1 at the nodes), to isolate the
   integration error of RK4 and of semi-implicit Euler.

Measured figures are in docs/physics.md; the asserts sit a little above them.
"""

from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import get_body_barycentric, solar_system_ephemeris
from astropy.time import Time
from hapsira.core.perturbations import J2_perturbation, third_body
from hapsira.core.propagation import func_twobody
from hapsira.core.propagation.cowell import cowell
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.astro import ephemeris as E

EPOCH = "2024-12-03T00:00:00"
DAY_S = 86400.0
DT_S = 10.0
GRID_S = 1800.0
INC_RAD = 0.05
SAMPLE_EVERY_S = 3600.0  # compare at 25 instants over the day


def geo_state(inc: float = INC_RAD):
    """Circular orbit at R_GEO on +x, inclined by `inc` so J2 acts out of plane too."""
    r0 = np.array([C.R_GEO_M, 0.0, 0.0])
    vc = np.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M)
    return r0, vc * np.array([0.0, np.cos(inc), np.sin(inc)])


# ----------------------------------------------------------------------------- hapsira reference
@pytest.fixture(scope="module")
def astropy_splines():
    """Geocentric Sun and Moon positions (km) from direct astropy calls, 120 s cubic spline."""
    grid = np.arange(0.0, DAY_S + 1200.0, 120.0)
    times = Time(EPOCH, scale="utc") + grid * u.s
    with solar_system_ephemeris.set("builtin"):
        earth = get_body_barycentric("earth", times).xyz.to_value(u.km).T
        sun = get_body_barycentric("sun", times).xyz.to_value(u.km).T
        moon = get_body_barycentric("moon", times).xyz.to_value(u.km).T
    return CubicSpline(grid, sun - earth), CubicSpline(grid, moon - earth)


def hapsira_reference(j2: bool, sun: bool, moon: bool, splines, tofs):
    k = C.MU_EARTH_M3PS2 / 1e9
    k_sun = C.MU_SUN_M3PS2 / 1e9
    k_moon = C.MU_MOON_M3PS2 / 1e9
    r_earth_km = C.R_EARTH_M / 1e3
    sun_km, moon_km = splines

    def f(t0, state, k):
        du = func_twobody(t0, state, k)
        if j2:
            du[3:] += J2_perturbation(t0, state, k, C.J2_EARTH, r_earth_km)
        if sun:
            du[3:] += third_body(t0, state, k, k_sun, sun_km)
        if moon:
            du[3:] += third_body(t0, state, k, k_moon, moon_km)
        return du

    r0, v0 = geo_state()
    rr, vv = cowell(k, r0 / 1e3, v0 / 1e3, tofs, rtol=1e-12, f=f)
    return np.array(rr) * 1e3, np.array(vv) * 1e3


CONFIGS = {  # name: (j2, sun, moon), position tolerance over the day (m)
    "two_body": ((False, False, False), 1e-3),
    "j2": ((True, False, False), 1e-3),
    "j2_sun_moon": ((True, True, True), 1e-2),
}


@pytest.fixture(scope="module")
def day_runs(astropy_splines):
    """Our RK4 trajectories and hapsira's references, sampled every SAMPLE_EVERY_S."""
    tofs = np.arange(0.0, DAY_S + 1.0, SAMPLE_EVERY_S)
    n = int(round(DAY_S / DT_S))
    every = int(round(SAMPLE_EVERY_S / DT_S))
    table = E.ephemeris_table(EPOCH, DAY_S, GRID_S)
    r0, v0 = geo_state()
    out = {}
    for name, (cfg, _tol) in CONFIGS.items():
        rs, vs = D.propagate(
            r0, v0, DT_S, n, table, GRID_S, D.force_model(*cfg), method="rk4", keep=True
        )
        ref_r, ref_v = hapsira_reference(*cfg, astropy_splines, tofs)
        out[name] = (rs[::every], vs[::every], ref_r, ref_v)
    return out


def test_constants_match_hapsira():
    from hapsira.bodies import Earth, Moon, Sun

    pairs = [
        (C.MU_EARTH_M3PS2, Earth.k.to_value(u.m**3 / u.s**2)),
        (C.R_EARTH_M, Earth.R.to_value(u.m)),
        (C.J2_EARTH, Earth.J2.value),
        (C.MU_SUN_M3PS2, Sun.k.to_value(u.m**3 / u.s**2)),
        (C.MU_MOON_M3PS2, Moon.k.to_value(u.m**3 / u.s**2)),
    ]
    for ours, theirs in pairs:
        assert ours == pytest.approx(theirs, rel=1e-8)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_rk4_matches_hapsira_cowell_over_one_day(day_runs, name):
    rs, vs, ref_r, ref_v = day_runs[name]
    tol = CONFIGS[name][1]
    err = np.linalg.norm(rs - ref_r, axis=1)
    verr = np.linalg.norm(vs - ref_v, axis=1)
    print(
        f"[measured] hapsira {name}: max position error {err.max():.3e} m over the day, "
        f"end {err[-1]:.3e} m, max velocity error {verr.max():.3e} m/s"
    )
    assert len(err) == 25
    assert err.max() < tol, f"{name}: max position error {err.max():.3e} m"
    assert err[-1] < tol
    assert verr.max() < tol * 1e-3  # ~1 orbit of 3 km/s: velocity error ~ n * position error


def test_reference_perturbations_are_large_compared_with_the_tolerance(day_runs):
    """The agreement above means something: each perturbation moves GEO by kilometres."""
    two_body = day_runs["two_body"][2]
    j2 = day_runs["j2"][2]
    full = day_runs["j2_sun_moon"][2]
    d_j2 = np.linalg.norm(j2[-1] - two_body[-1])
    d_3b = np.linalg.norm(full[-1] - j2[-1])
    print(
        f"[measured] one-day effect in the hapsira reference: J2 {d_j2:.1f} m, "
        f"Sun+Moon {d_3b:.1f} m"
    )
    assert d_j2 > 10e3  # ~20 km
    assert d_3b > 1e3  # Sun + Moon: ~10 km


# ----------------------------------------------------------------------------- DOP853 of OUR model
def dop853_own_model(r0, v0, t_end, table, grid_s, fm, t_eval, rtol=1e-13):
    """DOP853 reference of dynamics.acceleration, one solve per ephemeris node interval."""
    t_eval = np.asarray(t_eval, float)
    y = np.concatenate([r0, v0]).astype(float)
    out = np.empty((len(t_eval), 6))

    def rhs(t, s):
        e = D.interpolate(table, grid_s, t)[0]
        return np.concatenate([s[3:], D.acceleration(s[:3], e, fm)])

    edges = np.append(np.arange(0.0, t_end, grid_s), t_end)
    for a, b in zip(edges[:-1], edges[1:]):
        # max_step keeps the dense output (7th order) well below a micrometre between steps
        sol = solve_ivp(
            rhs, (a, b), y, method="DOP853", rtol=rtol, atol=1e-9, max_step=100.0, dense_output=True
        )
        assert sol.success
        sel = (t_eval >= a) & (t_eval <= b)
        out[sel] = sol.sol(t_eval[sel]).T
        y = sol.y[:, -1]
    return out


SPAN_S = 10_000.0


@pytest.fixture(scope="module")
def own_reference():
    table = E.ephemeris_table(EPOCH, SPAN_S, GRID_S)
    fm = D.force_model()
    r0, v0 = geo_state()
    t_eval = np.arange(0.0, SPAN_S + 0.5, 100.0)
    return table, fm, t_eval, dop853_own_model(r0, v0, SPAN_S, table, GRID_S, fm, t_eval)


def test_rk4_10s_matches_dop853_of_own_force_model(own_reference):
    table, fm, t_eval, ref = own_reference
    r0, v0 = geo_state()
    rs, vs = D.propagate(r0, v0, DT_S, int(SPAN_S / DT_S), table, GRID_S, fm, keep=True)
    err = np.linalg.norm(rs[::10] - ref[:, :3], axis=1)
    print(
        f"[measured] RK4 10 s vs DOP853 (own model), 10,000 s: max {err.max():.3e} m, "
        f"end {err[-1]:.3e} m"
    )
    # brief: < 1 mm; measured ~9e-8 m (the reference's own noise level)
    assert err.max() < 1e-6, f"max {err.max():.3e} m"


EULER_DRIFT_BAND_M = (1200.0, 1400.0)  # documented in docs/physics.md (measured 1288.7 m)


def test_semi_implicit_euler_drift_is_in_the_documented_band(own_reference):
    table, fm, t_eval, ref = own_reference
    r0, v0 = geo_state()
    errs = {}
    for dt in (1.0, 2.0):
        n = int(SPAN_S / dt)
        r, _ = D.propagate(r0, v0, dt, n, table, GRID_S, fm, method="semi_implicit_euler")
        errs[dt] = np.linalg.norm(r - ref[-1, :3])
    print(
        f"[measured] semi-implicit Euler vs DOP853 after 10,000 s: dt 1 s {errs[1.0]:.1f} m, "
        f"dt 2 s {errs[2.0]:.1f} m"
    )
    lo, hi = EULER_DRIFT_BAND_M
    assert lo < errs[1.0] < hi, f"Euler 1 s drift {errs[1.0]:.1f} m"
    # first order: doubling the step doubles the drift
    assert errs[2.0] / errs[1.0] == pytest.approx(2.0, rel=0.05)
