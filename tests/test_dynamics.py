"""Unit tests of the physics core (src/satavoid/astro/dynamics.py, ephemeris.py).

Measured figures are in docs/physics.md; each bound sits a little above what was measured,
so a regression in an integrator, the force model or the thrust bookkeeping fails a test.
"""

from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.time import Time
from scipy.optimize import brentq

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.astro import ephemeris as E

EPOCH = "2024-12-03T00:00:00"
DAY_S = 86400.0
GRID_S = 1800.0
MU = C.MU_EARTH_M3PS2
TWO_BODY = D.force_model(j2=False, sun=False, moon=False)
VE = 300.0 * C.G0_MPS2  # exhaust velocity at Isp = 300 s


def geo_state(inc: float = 0.05, speed_factor: float = 1.0):
    r0 = np.array([C.R_GEO_M, 0.0, 0.0])
    vc = np.sqrt(MU / C.R_GEO_M) * speed_factor
    return r0, vc * np.array([0.0, np.cos(inc), np.sin(inc)])


@pytest.fixture(scope="module")
def day_table():
    return E.ephemeris_table(EPOCH, DAY_S, GRID_S)


def energy_and_h(rs, vs):
    energy = 0.5 * np.sum(vs * vs, axis=-1) - MU / np.linalg.norm(rs, axis=-1)
    h = np.linalg.norm(np.cross(rs, vs), axis=-1)
    return energy, h


def relative_drift(x):
    return np.abs(x / x[0] - 1.0)


# ----------------------------------------------------------------------------- conservation
@pytest.mark.parametrize("speed_factor", [1.0, 1.1])  # circular, and e ~ 0.21
def test_rk4_two_body_conserves_energy_and_angular_momentum(day_table, speed_factor):
    r0, v0 = geo_state(speed_factor=speed_factor)
    rs, vs = D.propagate(r0, v0, 10.0, 8640, day_table, GRID_S, TWO_BODY, keep=True)
    energy, h = energy_and_h(rs, vs)
    # measured 1.7e-14 / 8.7e-15 (round-off level)
    assert relative_drift(energy).max() < 1e-12
    assert relative_drift(h).max() < 1e-12


def test_semi_implicit_euler_energy_error_is_bounded(day_table):
    r0, v0 = geo_state()
    rs, vs = D.propagate(
        r0, v0, 1.0, 86400, day_table, GRID_S, TWO_BODY, method="semi_implicit_euler", keep=True
    )
    energy, h = energy_and_h(rs, vs)
    de = relative_drift(energy)
    # first-order method: O(dt) energy error (measured max 5.3e-9) that oscillates, no drift
    assert 1e-10 < de.max() < 1e-8
    assert de[-1] < 1e-10  # back near its start after one orbit (measured 4e-13)
    # symplectic Euler conserves angular momentum exactly for a central force
    assert relative_drift(h).max() < 1e-12


def test_semi_implicit_euler_energy_error_does_not_grow_over_many_orbits(day_table):
    """LEO, 14 orbits in a day: the energy error of the last orbit equals that of the first."""
    r0 = np.array([7.0e6, 0.0, 0.0])
    v0 = 1.02 * np.sqrt(MU / 7.0e6) * np.array([0.0, np.cos(0.9), np.sin(0.9)])
    rs, vs = D.propagate(
        r0, v0, 1.0, 86400, day_table, GRID_S, TWO_BODY, method="semi_implicit_euler", keep=True
    )
    energy, _ = energy_and_h(rs, vs)
    de = relative_drift(energy)
    period = int(2 * np.pi * np.sqrt((1.0 / (2.0 / 7.0e6 - v0 @ v0 / MU)) ** 3 / MU))
    first, last = de[:period].max(), de[-period:].max()
    assert 1e-6 < first < 1e-4  # measured 4.18e-5
    assert last == pytest.approx(first, rel=1e-3)


# ----------------------------------------------------------------------------- accuracy, order
def exact_circular(t, inc=0.05):
    n = np.sqrt(MU / C.R_GEO_M**3)
    ct, st = np.cos(n * t), np.sin(n * t)
    return C.R_GEO_M * np.stack([ct, st * np.cos(inc), st * np.sin(inc)], axis=-1)


def test_rk4_is_fourth_order_against_the_exact_circular_orbit(day_table):
    r0, v0 = geo_state()
    errs = {}
    for dt in (60.0, 120.0, 240.0):
        r, _ = D.propagate(r0, v0, dt, int(DAY_S / dt), day_table, GRID_S, TWO_BODY)
        errs[dt] = np.linalg.norm(r - exact_circular(DAY_S))
    assert errs[120.0] / errs[60.0] == pytest.approx(16.0, rel=0.1)
    assert errs[240.0] / errs[120.0] == pytest.approx(16.0, rel=0.1)
    r, _ = D.propagate(r0, v0, 10.0, 8640, day_table, GRID_S, TWO_BODY)
    assert np.linalg.norm(r - exact_circular(DAY_S)) < 1e-5  # measured 5.9e-6 m


def test_geo_period_matches_keplers_third_law(day_table):
    r0, v0 = geo_state(inc=0.0)
    dt = 10.0
    rs, vs = D.propagate(r0, v0, dt, 8630, day_table, GRID_S, TWO_BODY, keep=True)
    y = rs[:, 1]
    k = int(np.nonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))[0][-1])  # return to angle 0

    def y_hermite(s):  # cubic Hermite of y inside step k, from positions and velocities
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return h00 * y[k] + h10 * dt * vs[k, 1] + h01 * y[k + 1] + h11 * dt * vs[k + 1, 1]

    t_return = (k + brentq(y_hermite, 0.0, 1.0, xtol=1e-14)) * dt
    kepler = 2 * np.pi * np.sqrt(C.R_GEO_M**3 / MU)
    assert kepler == pytest.approx(C.SIDEREAL_DAY_S, abs=1e-6)
    assert abs(t_return - kepler) < 1e-3  # brief: < 0.1 s; measured 1.5e-9 s


# ----------------------------------------------------------------------------- force model
def reference_acceleration(r, sun, moon, j2=True):
    """Eq. (2) + J2 written independently in plain numpy."""
    rn = np.linalg.norm(r)
    a = -MU * r / rn**3
    if j2:
        x, y, z = r
        f = 1.5 * C.J2_EARTH * MU * C.R_EARTH_M**2 / rn**5
        a = a + f * np.array(
            [x * (5 * z * z / rn**2 - 1), y * (5 * z * z / rn**2 - 1), z * (5 * z * z / rn**2 - 3)]
        )
    for mu_b, s in ((C.MU_SUN_M3PS2, sun), (C.MU_MOON_M3PS2, moon)):
        d = s - r
        a = a + mu_b * (d / np.linalg.norm(d) ** 3 - s / np.linalg.norm(s) ** 3)
    return a


def test_acceleration_matches_an_independent_implementation(day_table):
    rng = np.random.default_rng(7)
    e = D.interpolate(day_table, GRID_S, 4321.0)[0]
    rs = rng.normal(size=(20, 3)) * 2e7 + np.array([C.R_GEO_M, 0, 0])
    ours = D.acceleration(rs, e, D.force_model())
    for r, a in zip(rs, ours):
        ref = reference_acceleration(r, e[0:3], e[6:9])
        assert np.linalg.norm(a - ref) < 1e-12 * np.linalg.norm(ref)


def test_perturbation_magnitudes_at_geo(day_table):
    r = np.array([C.R_GEO_M, 0.0, 0.0])
    e = day_table[0]
    base = D.acceleration(r, e, TWO_BODY)
    a_j2 = np.linalg.norm(D.acceleration(r, e, D.force_model(True, False, False)) - base)
    a_sun = np.linalg.norm(D.acceleration(r, e, D.force_model(False, True, False)) - base)
    a_moon = np.linalg.norm(D.acceleration(r, e, D.force_model(False, False, True)) - base)
    # J2 in the equatorial plane: exactly 1.5 J2 mu Re^2 / r^4 (= 8.33e-6 m/s^2)
    assert a_j2 == pytest.approx(1.5 * C.J2_EARTH * MU * C.R_EARTH_M**2 / C.R_GEO_M**4, rel=1e-12)
    assert 7e-6 < a_j2 < 9e-6
    # third bodies are tidal (indirect term): mu_b r / d^3 * [1, 2], not mu_b / d^2
    for a, mu_b, s in ((a_sun, C.MU_SUN_M3PS2, e[0:3]), (a_moon, C.MU_MOON_M3PS2, e[6:9])):
        tidal = mu_b * C.R_GEO_M / np.linalg.norm(s) ** 3
        assert 0.8 * tidal < a < 2.3 * tidal
    assert 1e-6 < a_sun < 5e-6  # measured 2.0e-6
    assert 2e-6 < a_moon < 1.5e-5  # measured 3.5e-6
    assert a_j2 > a_sun


def test_each_force_switch_changes_a_one_day_geo_orbit(day_table):
    r0, v0 = geo_state()
    full, _ = D.propagate(r0, v0, 10.0, 8640, day_table, GRID_S, D.force_model())
    shifts = {}
    for name, cfg in {
        "j2": (False, True, True),
        "sun": (True, False, True),
        "moon": (True, True, False),
    }.items():
        r, _ = D.propagate(r0, v0, 10.0, 8640, day_table, GRID_S, D.force_model(*cfg))
        shifts[name] = np.linalg.norm(r - full)
    # measured: J2 19.7 km (DESIGN: ~20 km), Sun 4.6 km, Moon 9.5 km
    assert 15e3 < shifts["j2"] < 25e3
    assert shifts["sun"] > 1e3
    assert shifts["moon"] > 1e3


def test_backward_propagation_retraces_forward(day_table):
    r0, v0 = geo_state()
    acc = np.array([1e-3, -2e-3, 5e-4])
    fm = D.force_model()
    r1, v1 = D.propagate(r0, v0, 10.0, 20, day_table, GRID_S, fm, acc=acc)
    rb, vb = D.propagate(r1, v1, -10.0, 20, day_table, GRID_S, fm, t0_s=200.0, acc=acc)
    assert np.linalg.norm(r1 - r0) > 1e5
    assert np.linalg.norm(rb - r0) < 1e-6  # measured 2e-10 m
    assert np.linalg.norm(vb - v0) < 1e-9


def test_thrust_acceleration_is_integrated_consistently(day_table):
    """A held thrust acceleration: RK4 at 10 s against RK4 at 0.5 s (converged)."""
    r0, v0 = geo_state()
    acc = np.array([0.0, 0.15, 0.0])
    fm = D.force_model()
    coarse, _ = D.propagate(r0, v0, 10.0, 60, day_table, GRID_S, fm, acc=acc)
    fine, _ = D.propagate(r0, v0, 0.5, 1200, day_table, GRID_S, fm, acc=acc)
    coast, _ = D.propagate(r0, v0, 10.0, 60, day_table, GRID_S, fm)
    assert np.linalg.norm(coarse - fine) < 1e-6
    # 0.5 a t^2 along the thrust, to within the gravity-gradient coupling
    assert np.linalg.norm(coarse - coast) == pytest.approx(0.5 * 0.15 * 600.0**2, rel=1e-3)


def test_batched_advance_keeps_episodes_independent():
    """Two episodes with different epochs in one advance() call equal separate propagations."""
    tab_a = E.ephemeris_table(EPOCH, 3600.0, GRID_S)
    tab_b = E.ephemeris_table("2025-03-20T12:00:00", 3600.0, GRID_S)
    r_a, v_a = geo_state()
    r_b, v_b = geo_state(inc=0.1, speed_factor=1.001)
    fm = D.force_model()
    r = np.array([r_a, r_b, r_a])
    v = np.array([v_a, v_b, v_a])
    owner = np.array([0, 1, 1])
    t = np.array([0.0, 600.0])
    acc = np.zeros((3, 3))
    tables = np.ascontiguousarray(np.stack([tab_a, tab_b]))
    for _ in range(30):
        D.advance(r, v, owner, t, acc, 10.0, tables, GRID_S, fm, D.RK4)
        t += 10.0
    ref_a, _ = D.propagate(r_a, v_a, 10.0, 30, tab_a, GRID_S, fm)
    ref_b, _ = D.propagate(r_b, v_b, 10.0, 30, tab_b, GRID_S, fm, t0_s=600.0)
    ref_c, _ = D.propagate(r_a, v_a, 10.0, 30, tab_b, GRID_S, fm, t0_s=600.0)
    np.testing.assert_array_equal(r[0], ref_a)
    np.testing.assert_array_equal(r[1], ref_b)
    np.testing.assert_array_equal(r[2], ref_c)
    assert np.linalg.norm(r[2] - r[0]) > 1e-3  # the epoch (Sun/Moon geometry) matters


# ----------------------------------------------------------------------------- ephemeris
@pytest.mark.parametrize("epoch", [EPOCH, "2025-06-01T00:00:00"])
def test_ephemeris_interpolation_error_is_bounded(epoch):
    table = E.ephemeris_table(epoch, DAY_S, GRID_S)
    t = np.arange(0.0, DAY_S, 37.0)  # off-node times
    direct = E.body_states_gcrs(Time(epoch, scale="utc") + t * u.s)
    interp = D.interpolate(table, GRID_S, t)
    sun = np.linalg.norm(interp[:, 0:3] - direct[:, 0:3], axis=1).max()
    moon = np.linalg.norm(interp[:, 6:9] - direct[:, 6:9], axis=1).max()
    moon_v = np.linalg.norm(interp[:, 9:12] - direct[:, 9:12], axis=1).max()
    print(
        f"[measured] ephemeris {epoch}: Sun {sun:.4f} m, Moon {moon:.4f} m, "
        f"Moon velocity {moon_v:.2e} m/s"
    )
    # measured Sun 0.010 m, Moon 0.52 m (brief: < 1 m and < 5 m)
    assert sun < 0.02
    assert moon < 0.75
    assert moon_v < 1e-2
    # nodes are reproduced exactly
    nodes = D.interpolate(table, GRID_S, np.arange(0.0, DAY_S, GRID_S))
    np.testing.assert_allclose(nodes, table[: len(nodes)], rtol=0, atol=1e-6)


def _astropy_states(times: Time) -> np.ndarray:
    """Reference: astropy's public API, the geocentric difference of barycentric states."""
    from astropy.coordinates import get_body_barycentric_posvel, solar_system_ephemeris

    with solar_system_ephemeris.set("builtin"):
        er, ev = get_body_barycentric_posvel("earth", times)
        sr, sv = get_body_barycentric_posvel("sun", times)
        mr, mv = get_body_barycentric_posvel("moon", times)
    return np.concatenate([(sr - er).xyz.to_value(u.m).T, (sv - ev).xyz.to_value(u.m / u.s).T,
                           (mr - er).xyz.to_value(u.m).T, (mv - ev).xyz.to_value(u.m / u.s).T],
                          axis=1)


def test_builtin_ephemeris_is_bit_identical_to_astropy():
    """The direct ERFA path must reproduce astropy bit for bit (blueprints and trained
    weights depend on it), across the epochs the scenarios draw (a year from 2024-12-03,
    whole seconds) and the 25 years before (leap seconds included), at every node count."""
    rng = np.random.default_rng(20261213)
    base = Time(EPOCH, scale="utc")
    for i in range(400):
        lo, hi = (0.0, 365 * DAY_S) if i % 2 else (-25 * 365 * DAY_S, 0.0)  # no future UTC
        epoch = base + int(rng.uniform(lo, hi)) * u.s
        epoch = Time(epoch.strftime("%Y-%m-%dT%H:%M:%S"), format="isot", scale="utc")
        times = epoch + (np.arange(int(rng.integers(1, 50))) * GRID_S) * u.s
        ours = E.body_states_gcrs(times)
        ref = _astropy_states(times)
        assert ours.shape == ref.shape == (len(times), E.TABLE_WIDTH)
        np.testing.assert_array_equal(ours, ref, err_msg=f"epoch {epoch.isot}")
    # and a table through the cache equals the reference at its nodes
    table = E.ephemeris_table("2025-07-04T12:34:56", 3 * GRID_S, GRID_S)
    nodes = Time("2025-07-04T12:34:56", scale="utc") + (np.arange(len(table)) * GRID_S) * u.s
    np.testing.assert_array_equal(table, _astropy_states(nodes))


def test_ephemeris_table_rejects_bad_duration():
    with pytest.raises(ValueError):
        E.ephemeris_table(EPOCH, -1.0)
    with pytest.raises(ValueError):
        E.ephemeris_table(EPOCH, float("nan"))


# ----------------------------------------------------------------------------- thrust and fuel
def test_thrust_and_fuel_follows_the_rocket_equation():
    action = np.array([[0.3, -0.4, 0.0], [2.0, 0.0, 0.0], [-5.0, 5.0, 5.0], [0.0, 0.0, 0.0]])
    mass = np.array([1000.0, 900.0, 1200.0, 1000.0])
    fuel = np.full(4, 300.0)
    acc, dv, used = D.thrust_and_fuel(action, mass, fuel, 0.15, 10.0, 300.0)
    clipped = np.clip(action, -1, 1)
    np.testing.assert_allclose(acc, clipped * 0.15, rtol=1e-15)
    np.testing.assert_allclose(dv, np.linalg.norm(clipped, axis=1) * 0.15 * 10.0, rtol=1e-15)
    np.testing.assert_allclose(used, mass * (1 - np.exp(-dv / VE)), rtol=1e-12)
    assert dv[0] == pytest.approx(0.75) and dv[3] == 0.0 and used[3] == 0.0


def test_burn_larger_than_the_fuel_uses_exactly_the_remaining_fuel():
    action = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    mass = np.array([1000.0, 500.0])
    fuel = np.array([1e-3, 0.0])
    acc, dv, used = D.thrust_and_fuel(action, mass, fuel, 0.15, 10.0, 300.0)
    assert used[0] == 1e-3
    assert dv[0] == pytest.approx(VE * np.log(1000.0 / (1000.0 - 1e-3)), rel=1e-9)
    assert np.linalg.norm(acc[0]) * 10.0 == pytest.approx(dv[0], rel=1e-12)
    np.testing.assert_allclose(acc[0] / np.linalg.norm(acc[0]), [2**-0.5, 2**-0.5, 0.0])
    # no fuel: no thrust
    assert used[1] == 0.0 and dv[1] == 0.0
    np.testing.assert_array_equal(acc[1], 0.0)


def test_repeated_burns_until_empty_match_tsiolkovsky():
    mass, fuel = np.array([1000.0]), np.array([5.0])
    total_dv, burns = 0.0, 0
    for _ in range(200):
        acc, dv, used = D.thrust_and_fuel(
            np.array([[1.0, 0.0, 0.0]]), mass, fuel, 0.15, 10.0, 300.0
        )
        if used[0] == 0.0:
            assert dv[0] == 0.0 and not acc.any()
            break
        total_dv += dv[0]
        mass, fuel = mass - used, fuel - used
        burns += 1
        assert fuel[0] >= 0.0
    budget = VE * np.log(1000.0 / 995.0)  # 14.74 m/s: 9 full 1.5 m/s burns and a partial one
    print(f"[measured] burns {burns}, fuel left {fuel[0]:.3e} kg, dv {total_dv:.12f} m/s")
    assert burns == int(np.ceil(budget / 1.5)) == 10
    assert fuel[0] == 0.0  # exactly: the last, scaled burn uses exactly the fuel left
    assert total_dv == pytest.approx(budget, rel=1e-9)


def test_check_actions_rejects_nan_inf_and_wrong_shape():
    ok = D.check_actions([[0.1, 5.0, -3.0], [0.0, 0.0, 0.0]], 2)  # out of range: clipped later
    assert ok.shape == (2, 3) and ok.dtype == float
    bad = [
        np.array([[np.nan, 0, 0], [0, 0, 0]]),
        np.array([[0, 0, 0], [0, np.inf, 0]]),
        np.array([[0, 0, -np.inf], [0, 0, 0]]),
        np.zeros(3),
        np.zeros((2, 4)),
        np.zeros((3, 3)),
        np.zeros((2, 3, 1)),
    ]
    for a in bad:
        with pytest.raises(D.InvalidActionError):
            D.check_actions(a, 2)
    assert issubclass(D.InvalidActionError, ValueError)


# ----------------------------------------------------------------------------- geometry
def test_rtn_basis_is_orthonormal_with_r_radial():
    rng = np.random.default_rng(3)
    r = rng.normal(size=(50, 3)) * 4e7
    v = rng.normal(size=(50, 3)) * 3e3
    B = D.rtn_basis(r, v)
    assert B.shape == (50, 3, 3)
    np.testing.assert_allclose(
        B @ np.swapaxes(B, -1, -2), np.broadcast_to(np.eye(3), B.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(B), 1.0, atol=1e-14)
    np.testing.assert_allclose(B[:, 0], r / np.linalg.norm(r, axis=1, keepdims=True), atol=1e-15)
    h = np.cross(r, v)
    np.testing.assert_allclose(B[:, 2], h / np.linalg.norm(h, axis=1, keepdims=True), atol=1e-15)
    assert (np.einsum("ij,ij->i", B[:, 1], v) > 0).all()  # T along the motion


def rotated(vectors, seed=11):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return [np.asarray(x, float) @ q.T for x in vectors]


def test_segment_min_distance_finds_a_miss_between_samples():
    # 1.5 km/s, 10 s step, closest approach 20 m at t = 3.7 s
    w = np.array([1500.0, 0.0, 0.0])
    miss = np.array([0.0, 20.0, 0.0])
    p0, p1 = miss + w * (0.0 - 3.7), miss + w * (10.0 - 3.7)
    p0, p1, w = rotated([p0, p1, w])
    d, s = D.segment_min_distance(p0, w, p1, w, 10.0)
    assert np.linalg.norm(p0) > 5000 and np.linalg.norm(p1) > 9000  # samples see no danger
    assert d == pytest.approx(20.0, abs=1e-6)
    assert s == pytest.approx(0.37, abs=1e-9)


def test_segment_min_distance_endpoints_and_stationary():
    x = np.array([1.0, 0.0, 0.0])
    cases = [  # p0, w0, p1, w1, expected d, expected s
        (100 * x, 10 * x, 200 * x, 10 * x, 100.0, 0.0),  # receding: start
        (300 * x, -10 * x, 200 * x, -10 * x, 200.0, 1.0),  # still closing: end
        (np.array([30.0, 40, 0]), np.zeros(3), np.array([30.0, 40, 0]), np.zeros(3), 50.0, 0.0),
    ]
    p0, w0, p1, w1, dexp, sexp = (np.array(c) for c in zip(*cases))
    d, s = D.segment_min_distance(p0, w0, p1, w1, 10.0)
    assert d.shape == (3,)
    np.testing.assert_allclose(d, dexp, atol=1e-9)
    np.testing.assert_allclose(s, sexp, atol=1e-12)


@pytest.mark.parametrize("dt", [10.0, 60.0, 300.0])
def test_segment_min_distance_on_curved_paths_finds_the_global_minimum(dt):
    """A thrusting agent (0.15 m/s^2) at low relative speed bends the relative path, so |p|^2
    can have several local minima inside a step. The motion p0 + w t + a t^2 / 2 is a cubic
    (Hermite-exact), and its true minimum comes from the real roots of the cubic p.p'."""
    rng = np.random.default_rng(int(dt))
    n = 400
    a = rng.normal(size=(n, 3))
    a *= (0.15 / np.linalg.norm(a, axis=1))[:, None]
    w = rng.normal(size=(n, 3)) * rng.choice([0.3, 1.0, 3.0, 30.0], n)[:, None]
    tc = rng.uniform(0.0, dt, n)
    miss = rng.normal(size=(n, 3)) * rng.choice([1.0, 5.0, 20.0, 100.0], n)[:, None] * dt / 10
    p0 = miss - w * tc[:, None] - 0.5 * a * tc[:, None] ** 2
    p1 = p0 + w * dt + 0.5 * a * dt**2
    w1 = w + a * dt
    d, s = D.segment_min_distance(p0, w, p1, w1, dt)
    for i in range(n):
        coeffs = [0.5 * a[i] @ a[i], 1.5 * w[i] @ a[i], p0[i] @ a[i] + w[i] @ w[i], p0[i] @ w[i]]
        roots = np.roots(coeffs)
        t = np.concatenate([[0.0, dt], roots.real[(abs(roots.imag) < 1e-9)]])
        t = t[(t >= 0.0) & (t <= dt)]
        dist = np.linalg.norm(p0[i] + np.outer(t, w[i]) + 0.5 * np.outer(t**2, a[i]), axis=1)
        assert d[i] == pytest.approx(dist.min(), abs=1e-6), f"case {i}"
        p_s = p0[i] + w[i] * s[i] * dt + 0.5 * a[i] * (s[i] * dt) ** 2
        assert np.linalg.norm(p_s) == pytest.approx(d[i], abs=1e-9)


def test_segment_min_distance_on_a_real_crossing_at_geo(day_table):
    """Inclined crosser at ~1 km/s: from the 10 s step's end states only, recover the 20 m miss
    that a fine (0.01 s) propagation of both objects shows."""
    fm = D.force_model()
    r_a, v_a = geo_state(inc=0.0)
    v_rel = np.array([0.0, -300.0, 950.0])
    miss = np.cross(v_rel, [1.0, 0.0, 0.0])
    miss *= 20.0 / np.linalg.norm(miss)
    r0 = np.array([r_a, r_a + miss])
    v0 = np.array([v_a, v_a + v_rel])
    t_tca = 3.7
    back, back_v = D.propagate(
        r0, v0, -0.01, int(round(t_tca / 0.01)), day_table, GRID_S, fm, t0_s=t_tca, keep=True
    )
    fwd, fwd_v = D.propagate(
        r0, v0, 0.01, int(round((10 - t_tca) / 0.01)), day_table, GRID_S, fm, t0_s=t_tca, keep=True
    )
    start_r, start_v, end_r, end_v = back[-1], back_v[-1], fwd[-1], fwd_v[-1]
    fine = np.concatenate([back[::-1], fwd[1:]])
    true_min = np.linalg.norm(fine[:, 1] - fine[:, 0], axis=1).min()
    p0, w0 = start_r[1] - start_r[0], start_v[1] - start_v[0]
    p1, w1 = end_r[1] - end_r[0], end_v[1] - end_v[0]
    d, s = D.segment_min_distance(p0, w0, p1, w1, 10.0)
    assert min(np.linalg.norm(p0), np.linalg.norm(p1)) > 3000
    assert true_min == pytest.approx(20.0, abs=1e-3)
    assert d == pytest.approx(true_min, abs=1e-3)
    assert s == pytest.approx(0.37, abs=1e-4)


def test_episode_min_distance_equals_the_min_of_the_per_pair_minima():
    """The core's per-episode closest approach skips pairs whose Hermite distance bound
    rules them out; the result must be exactly the min over unmasked pairs of
    segment_min_distance, folded into what `out` already held (earlier substeps)."""
    rng = np.random.default_rng(17)
    B, N, dt = 64, 40, 10.0
    # log-uniform ranges 10 m .. 200 km, speeds 1 m/s .. 1.5 km/s, plus curved paths
    p0 = rng.normal(size=(B, N, 3))
    p0 *= (10 ** rng.uniform(1, 5.3, (B, N)) / np.linalg.norm(p0, axis=-1))[..., None]
    w0 = rng.normal(size=(B, N, 3))
    w0 *= (10 ** rng.uniform(0, 3.2, (B, N)) / np.linalg.norm(w0, axis=-1))[..., None]
    w1 = w0 + rng.normal(size=(B, N, 3)) * 0.5  # a thrusting agent bends the path
    p1 = p0 + 0.5 * (w0 + w1) * dt
    # some pairs pass right through the step
    hit = rng.random((B, N)) < 0.05
    p0[hit] = -w0[hit] * dt * rng.uniform(0.1, 0.9, hit.sum())[:, None]
    p1[hit] = p0[hit] + w0[hit] * dt
    w1[hit] = w0[hit]
    mask = rng.random((B, N)) < 0.8
    mask[0] = False  # an episode with no debris at all

    # episodes where the minimum is a curved path whose endpoints are not the nearest: the
    # path leaves and returns to (d, 0, 0), m0 = -m1 along x, and dips to d - a/4 mid-step,
    # while another object sits at `other` (only the Hermite bulge term of the bound keeps
    # the loop from being skipped)
    def loop(b, d, a, other):
        mask[b] = False
        mask[b, :2] = True
        p0[b, 0] = p1[b, 0] = (d, 0.0, 0.0)
        w0[b, 0] = (-a / dt, 0.0, 0.0)
        w1[b, 0] = (a / dt, 0.0, 0.0)
        p0[b, 1] = p1[b, 1] = (0.0, other, 0.0)
        w0[b, 1] = w1[b, 1] = 0.0

    loop(1, 100.0, 390.0, 50.0)  # dips to 2.5 m; the other object stays at 50 m
    loop(2, 100.0, 12.0, 98.0)  # dips to 97 m, just below the other's 98 m
    per_pair, _ = D.segment_min_distance(p0, w0, p1, w1, dt)
    ref = np.where(mask, per_pair, np.inf).min(axis=1)
    out = np.full(B, np.inf)
    D.episode_min_distance(p0, w0, p1, w1, mask, dt, out)
    np.testing.assert_array_equal(out, ref)
    assert out[0] == np.inf and np.isfinite(out[1:]).all()
    assert out[1] == pytest.approx(2.5, abs=1e-9) and out[2] == pytest.approx(97.0, abs=1e-9)
    assert (ref < 100.0).sum() > 5  # close passes were part of it
    # folding: a smaller value already in `out` stays; a larger one is replaced
    prior = np.where(np.arange(B) % 2 == 0, 0.5 * ref, 2.0 * ref)
    out = prior.copy()
    D.episode_min_distance(p0, w0, p1, w1, mask, dt, out)
    np.testing.assert_array_equal(out, np.minimum(prior, ref))


# ----------------------------------------------------------------------------- RTN frame
def test_rtn_basis_kernel_is_bit_identical_to_numpy():
    """The kernel's rows R = r/|r|, T = N x R, N = h/|h| equal the numpy expressions
    (np.cross, np.linalg.norm) it replaced bit for bit, for strided views, broadcasting and
    extra axes: observations, RTN thrust and so the trained weights depend on them."""
    rng = np.random.default_rng(5)
    r = rng.normal(size=(5000, 3)) * C.R_GEO_M
    v = rng.normal(size=(5000, 3)) * 3.0e3
    basis = D.rtn_basis(r, v)
    rh = r / np.linalg.norm(r, axis=-1, keepdims=True)
    h = np.cross(r, v)
    nh = h / np.linalg.norm(h, axis=-1, keepdims=True)
    ref = np.stack([rh, np.cross(nh, rh), nh], axis=-2)
    np.testing.assert_array_equal(basis, ref)
    # strided views (the core's agent rows), broadcasting and extra leading axes agree
    rv = np.stack([r, v], axis=1)  # (n, 2, 3): rv[:, 0] is a strided view
    np.testing.assert_array_equal(D.rtn_basis(rv[:, 0], rv[:, 1]), basis)
    np.testing.assert_array_equal(D.rtn_basis(r.reshape(50, 100, 3), v.reshape(50, 100, 3)),
                                  basis.reshape(50, 100, 3, 3))
    np.testing.assert_array_equal(D.rtn_basis(r[0], v[:4]), D.rtn_basis(np.tile(r[0], (4, 1)),
                                                                         v[:4]))
