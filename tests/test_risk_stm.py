"""State-transition matrix and covariance propagation (src/satavoid/risk/stm.py).

Phi is checked against the core itself: central finite differences of `dynamics.propagate`
and Monte Carlo samples propagated with it. Errors of Phi are measured on the scaled matrix
S^-1 Phi S, S = diag(1, 1, 1, 1/T, 1/T, 1/T), T = |r0| / |v0| (~1/n): Phi of the state
(r / |r0|, v / |v0|), so that the rr, rv, vr and vv blocks (units 1, s, 1/s, 1) weigh alike
in the relative Frobenius norm instead of the rv block (~1e4 s) hiding the others.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.astro import ephemeris as E
from satavoid.risk import covariance as COV
from satavoid.risk import stm as S

EPOCH = "2024-12-03T00:00:00"
DAY_S = 86400.0
GRID_S = 1800.0
DT_S = 10.0
MU = C.MU_EARTH_M3PS2
FULL = D.force_model(j2=True, sun=True, moon=True)
NO_GRAVITY = np.array([0.0, 0.0, C.R_EARTH_M, 0.0, 0.0])  # mu = 0: free motion
PHI_RTOL = 1e-5


@pytest.fixture(scope="module")
def table():
    return E.ephemeris_table(EPOCH, DAY_S, GRID_S)


def geo_state():
    vc = np.sqrt(MU / C.R_GEO_M)
    return np.array([C.R_GEO_M, 0.0, 0.0]), vc * np.array([0.0, np.cos(0.05), np.sin(0.05)])


def leo_state():
    r = 7.0e6
    vc = np.sqrt(MU / r)
    return np.array([r, 0.0, 0.0]), vc * np.array([0.0, np.cos(0.9), np.sin(0.9)])


ORBITS = {"geo": (geo_state, DAY_S), "leo": (leo_state, 1000.0)}


def scaled(phi, r0, v0):
    T = np.linalg.norm(r0) / np.linalg.norm(v0)
    s = np.array([1.0, 1.0, 1.0, 1.0 / T, 1.0 / T, 1.0 / T])
    return phi * s[None, :] / s[:, None]  # S^-1 Phi S


def phi_error(phi, ref, r0, v0):
    a, b = scaled(phi, r0, v0), scaled(ref, r0, v0)
    return np.linalg.norm(a - b) / np.linalg.norm(b)


_FD_CACHE: dict = {}


def fd_phi(orbit: str, table, rel_step: float = 1e-6):
    """Central differences of the core's propagation over the orbit's span.

    Step: 1e-6 of |r0| (42 m at GEO, 7 m in LEO) and of |v0|. The truncation error is
    (step / |r0|)^2 ~ 1e-12 times the second derivatives; the round-off of the propagated
    positions (~1e-8 m after a day of 10 s steps) over the step is ~1e-9. Measured at GEO:
    rel_step 1e-4 / 1e-5 / 1e-6 / 1e-7 / 1e-8 give 7e-7 / 7e-9 / 3e-9 / 4e-8 / 3e-7.
    """
    key = (orbit, rel_step)
    if key not in _FD_CACHE:
        make, span = ORBITS[orbit]
        r0, v0 = make()
        x0 = np.concatenate([r0, v0])
        h = rel_step * np.r_[[np.linalg.norm(r0)] * 3, [np.linalg.norm(v0)] * 3]
        X = np.repeat(x0[None], 12, axis=0)
        for j in range(6):
            X[2 * j, j] += h[j]
            X[2 * j + 1, j] -= h[j]
        r, v = D.propagate(X[:, :3], X[:, 3:], DT_S, int(span / DT_S), table, GRID_S, FULL)
        Y = np.concatenate([r, v], axis=1)
        _FD_CACHE[key] = np.stack([(Y[2 * j] - Y[2 * j + 1]) / (2 * h[j]) for j in range(6)],
                                  axis=1)
    return _FD_CACHE[key]


# ----------------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("where", ["geo", "leo", "off_plane"])
def test_acceleration_gradient_matches_finite_differences_term_by_term(table, where):
    """G = da/dr of each term (point mass, J2, Sun, Moon, all) against central differences
    of the core's `acceleration`; symmetric and traceless (harmonic potentials)."""
    r = {"geo": geo_state()[0], "leo": leo_state()[0],
         "off_plane": np.array([3.1e6, -5.2e6, 4.4e6])}[where]
    ephem = D.interpolate(table, GRID_S, 1234.5)[0]
    pm = D.force_model(j2=False, sun=False, moon=False)
    cases = {
        "all": (FULL, None, 1.0),
        "point_mass": (pm, None, 1.0),
        "j2": (D.force_model(j2=True, sun=False, moon=False), pm, 100.0),  # minus the point mass
        "sun": (np.array([0.0, 0.0, C.R_EARTH_M, C.MU_SUN_M3PS2, 0.0]), None, 1000.0),
        "moon": (np.array([0.0, 0.0, C.R_EARTH_M, 0.0, C.MU_MOON_M3PS2]), None, 1000.0),
    }
    for name, (fm, minus, step_m) in cases.items():
        def acc(x, fm=fm, minus=minus):
            a = D.acceleration(x, ephem, fm)
            return a if minus is None else a - D.acceleration(x, ephem, minus)

        fd = np.stack([(acc(r + step_m * e) - acc(r - step_m * e)) / (2 * step_m)
                       for e in np.eye(3)], axis=1)
        g = S.acceleration_gradient(r, ephem, fm)
        if minus is not None:
            g = g - S.acceleration_gradient(r, ephem, minus)
        err = np.linalg.norm(g - fd) / np.linalg.norm(fd)
        assert err < 1e-6, (name, err)
        assert np.array_equal(g, g.T), name
        assert abs(np.trace(g)) < 1e-12 * np.linalg.norm(g), name


def test_acceleration_gradient_is_batched_over_bodies(table):
    ephem = D.interpolate(table, GRID_S, 100.0)[0]
    r = np.stack([geo_state()[0], leo_state()[0], [3.1e6, -5.2e6, 4.4e6]])
    g = S.acceleration_gradient(r.reshape(3, 1, 3), ephem, FULL)
    assert g.shape == (3, 1, 3, 3)
    for m in range(3):
        assert np.array_equal(g[m, 0], S.acceleration_gradient(r[m], ephem, FULL))


# ----------------------------------------------------------------------------- trajectory
@pytest.mark.parametrize("method", ["rk4", "semi_implicit_euler"])
def test_trajectory_is_bit_identical_to_core_propagate(table, method):
    rg, vg = geo_state()
    rl, vl = leo_state()
    r0 = np.stack([rg, rl, rg + [0.0, 5e3, -2e3]]).reshape(3, 1, 3)
    v0 = np.stack([vg, vl, vg + [0.3, 0.0, 0.1]]).reshape(3, 1, 3)
    t_out = np.array([0.0, 10.0, 10.0, 500.0, 3600.0])
    tr = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S, method=method)
    rs, vs = D.propagate(r0, v0, DT_S, 360, table, GRID_S, FULL, method=method, keep=True)
    n = (t_out / DT_S).astype(int)
    assert tr.r_m.shape == (5, 3, 1, 3) and tr.phi.shape == (5, 3, 1, 6, 6)
    assert np.array_equal(tr.r_m, rs[n])
    assert np.array_equal(tr.v_mps, vs[n])
    single = S.propagate_with_stm(rg, vg, [3600.0], table, GRID_S, FULL, DT_S, method=method)
    assert single.r_m.shape == (1, 3) and single.phi.shape == (1, 6, 6)
    assert np.array_equal(single.r_m[0], rs[-1, 0, 0])


# ----------------------------------------------------------------------------- Phi
@pytest.mark.parametrize("orbit", ["geo", "leo"])
def test_phi_matches_finite_differences_of_core(table, orbit):
    """GEO: 1 day, J2 + Sun + Moon (measured 3.4e-9); LEO: 1,000 s (measured 4.3e-10)."""
    make, span = ORBITS[orbit]
    r0, v0 = make()
    tr = S.propagate_with_stm(r0, v0, [span], table, GRID_S, FULL, DT_S)
    err = phi_error(tr.phi[0], fd_phi(orbit, table), r0, v0)
    assert err < PHI_RTOL * 1e-2, err  # two orders of margin under the 1e-5 requirement


@pytest.mark.parametrize("orbit, dropped", [
    ("geo", "j2"), ("geo", "sun_moon"), ("geo", "moon"), ("leo", "j2")])
def test_dropping_a_gradient_term_breaks_the_tolerance(table, orbit, dropped):
    """The J2 and third-body gradients matter at the 1e-5 tolerance: without them in the
    variational equations (the trajectory unchanged) Phi misses the finite differences by
    more than 1e-5 (GEO day measured: no J2 7.6e-4, no Sun/Moon 1.6e-4, no Moon 1.1e-4)."""
    make, span = ORBITS[orbit]
    r0, v0 = make()
    jac = {"j2": D.force_model(j2=False), "sun_moon": D.force_model(sun=False, moon=False),
           "moon": D.force_model(moon=False)}[dropped]
    ref = fd_phi(orbit, table)
    full = S.propagate_with_stm(r0, v0, [span], table, GRID_S, FULL, DT_S).phi[0]
    part = S.propagate_with_stm(r0, v0, [span], table, GRID_S, FULL, DT_S,
                                jacobian_fm=jac).phi[0]
    assert phi_error(full, ref, r0, v0) < PHI_RTOL
    assert phi_error(part, ref, r0, v0) > 3 * PHI_RTOL


@pytest.mark.parametrize("method", ["rk4", "semi_implicit_euler"])
@pytest.mark.parametrize("orbit", ["geo", "leo"])
def test_phi_starts_at_identity_and_preserves_volume(table, orbit, method):
    make, span = ORBITS[orbit]
    r0, v0 = make()
    t_out = np.linspace(0.0, span, 11)
    phi = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S, method=method).phi
    assert np.array_equal(phi[0], np.eye(6))
    det = np.linalg.det(phi)
    # Hamiltonian flow: det = 1 (semi-implicit Euler is symplectic; RK4 to its error level)
    assert np.abs(det - 1.0).max() < 1e-9, det - 1.0
    assert np.abs(scaled(phi[-1], r0, v0) - np.eye(6)).max() > 0.1  # it did move


def test_phi_composes(table):
    """Phi(t2, 0) = Phi(t2, t1) Phi(t1, 0); Phi(t2, t1) from a propagation that starts at
    the state at t1 with the table from t1 on (t1 a node of the table, so the same Sun/Moon
    interpolant)."""
    r0, v0 = geo_state()
    t1, t2 = 5400.0, 19800.0
    a = S.propagate_with_stm(r0, v0, [t1, t2], table, GRID_S, FULL, DT_S)
    b = S.propagate_with_stm(a.r_m[0], a.v_mps[0], [t2 - t1], table[int(t1 / GRID_S):],
                             GRID_S, FULL, DT_S)
    err = phi_error(b.phi[0] @ a.phi[0], a.phi[1], r0, v0)
    assert err < 1e-12, err  # measured 1.6e-15
    assert phi_error(a.phi[0], a.phi[1], r0, v0) > 0.1  # not trivially equal


def test_propagating_phi_is_fast(table):
    """100 bodies, 100 output steps (one 10 s integration step each): measured ~11 ms."""
    rng = np.random.default_rng(3)
    rg, vg = geo_state()
    r0 = rg + rng.normal(0.0, 1e4, (100, 3))
    v0 = vg + rng.normal(0.0, 1.0, (100, 3))
    t_out = DT_S * np.arange(1, 101)
    S.propagate_with_stm(r0[:2], v0[:2], t_out[:2], table, GRID_S, FULL, DT_S)  # JIT / cache
    start = time.perf_counter()
    tr = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S)
    elapsed = time.perf_counter() - start
    assert tr.phi.shape == (100, 100, 6, 6)
    assert elapsed < 0.5, elapsed


# ----------------------------------------------------------------------------- covariance
def random_spd(rng, sig_r, sig_v, rank=6):
    a = rng.normal(size=(6, rank))
    c = a @ a.T
    d = np.r_[[sig_r] * 3, [sig_v] * 3] / np.sqrt(np.diag(c))
    return c * d[:, None] * d[None, :]


def whitened_deviation(samples, cov):
    """Max |W - I| entry over its standard error, W = L^-1 Cov_sample L^-T (P = L L^T).
    If the samples have covariance P, W is Wishart(I, N-1) / (N-1): diagonal entries have a
    standard deviation sqrt(2 / N), off-diagonal ones sqrt(1 / N)."""
    n = len(samples)
    L = np.linalg.cholesky(cov)
    w = np.linalg.solve(L, np.linalg.solve(L, np.cov(samples.T)).T)
    se = np.where(np.eye(6, dtype=bool), np.sqrt(2.0 / n), np.sqrt(1.0 / n))
    return (np.abs(w - np.eye(6)) / se).max()


def test_covariance_matches_monte_carlo_of_the_core(table):
    """20,000 seeded samples of a correlated P0 (100 m, 0.1 m/s) in LEO, propagated 1,000 s
    with the core: sample covariance = Phi P0 Phi^T within 5 standard errors of every entry
    of the whitened matrix (21 entries: a false alarm has probability ~1e-5). The span is
    linear: the second-order terms are ~sigma_r / r ~ 1e-5 of the first-order ones, far below
    the 0.7% sampling error (measured statistic 1.75). It has power: the unpropagated P0
    fails it (1.7e5), and so does Phi without the J2 gradient (17.7)."""
    rng = np.random.default_rng(20240)
    r0, v0 = leo_state()
    p0 = random_spd(rng, 100.0, 0.1)
    x = np.concatenate([r0, v0]) + rng.multivariate_normal(np.zeros(6), p0, size=20_000)
    r, v = D.propagate(x[:, :3], x[:, 3:], DT_S, 100, table, GRID_S, FULL)
    phi = S.propagate_with_stm(r0, v0, [1000.0], table, GRID_S, FULL, DT_S).phi
    p = S.propagate_covariance(phi, p0, [1000.0])[0]
    samples = np.concatenate([r, v], axis=1)
    assert whitened_deviation(samples, p) < 5.0
    assert whitened_deviation(samples, p0) > 100.0
    no_j2 = S.propagate_with_stm(r0, v0, [1000.0], table, GRID_S, FULL, DT_S,
                                 jacobian_fm=D.force_model(j2=False)).phi
    assert whitened_deviation(samples, S.propagate_covariance(no_j2, p0, [1000.0])[0]) > 10.0


def test_process_noise_matches_monte_carlo_of_the_core(table):
    """GEO, 600 s: P0 (10 m, 1 cm/s) plus white acceleration noise q = 1e-3 m/s^1.5, simulated
    in the core as a random acceleration held over each 10 s step with variance q^2 / dt per
    axis (its covariance differs from white noise's by 1 / (4 N^2) ~ 1e-4 relative after
    N = 60 steps). Output every 60 s: the in-interval free-motion Q_k errs by (n 60 s)^2 ~
    2e-5. The same prediction without process noise fails."""
    rng = np.random.default_rng(7)
    r0, v0 = geo_state()
    p0 = random_spd(rng, 10.0, 0.01)
    q = 1e-3
    n = 20_000
    x = np.concatenate([r0, v0]) + rng.multivariate_normal(np.zeros(6), p0, size=n)
    r, v = x[:, :3].copy(), x[:, 3:].copy()
    for k in range(60):
        acc = rng.normal(0.0, q / np.sqrt(DT_S), (n, 3))
        r, v = D.propagate(r, v, DT_S, 1, table, GRID_S, FULL, t0_s=k * DT_S, acc=acc)
    t_out = 60.0 * np.arange(1, 11)
    phi = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S).phi
    samples = np.concatenate([r, v], axis=1)
    p = S.propagate_covariance(phi, p0, t_out, q)[-1]
    assert whitened_deviation(samples, p) < 5.0
    assert whitened_deviation(samples, S.propagate_covariance(phi, p0, t_out, 0.0)[-1]) > 20.0


def test_process_noise_free_motion_is_the_double_integrator(table):
    """No gravity (mu = 0): P0 = 0 grows exactly as q^2 [[t^3/3, t^2/2], [t^2/2, t]] per axis,
    whatever the output spacing (the step recursion is exact for free motion)."""
    q = 2.5e-4
    r0, v0 = leo_state()
    t_out = np.array([10.0, 30.0, 100.0, 1000.0, 5000.0])
    phi = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, NO_GRAVITY, DT_S).phi
    p = S.propagate_covariance(phi, np.zeros((6, 6)), t_out, q)
    for k, t in enumerate(t_out):
        want = np.kron(np.array([[t**3 / 3, t**2 / 2], [t**2 / 2, t]]), np.eye(3)) * q**2
        assert np.allclose(p[k], want, rtol=1e-12, atol=1e-12 * np.abs(want).max()), t
    assert np.allclose(S.white_noise_acceleration_q(t_out[-1], q), p[-1], rtol=1e-12)
    # backwards: the same variances, the position-velocity correlation changes sign
    back = S.propagate_with_stm(r0, v0, -t_out, table[:2], GRID_S, NO_GRAVITY, -DT_S).phi
    pb = S.propagate_covariance(back, np.zeros((6, 6)), -t_out, q)
    flip = np.kron(np.array([[1.0, -1.0], [-1.0, 1.0]]), np.ones((3, 3)))
    assert np.allclose(pb, p * flip, rtol=1e-12, atol=1e-12 * np.abs(p).max())


def test_process_noise_short_time_limit_with_gravity(table):
    """GEO with the full force model, P0 = 0: the position variance per axis tends to
    q^2 t^3 / 3, with the gravity-gradient correction of the series H(tau) = tau I +
    G tau^3 / 6: P_rr = q^2 (t^3 / 3 I + G t^5 / 15), i.e. ratio - 1 = G_ii t^2 / 5 (radial
    +0.4 (n t)^2, the others -0.2 (n t)^2; measured to 0.7% of (n t)^2 at 100 s)."""
    r0, v0 = geo_state()
    q = 1e-3
    t_out = DT_S * np.arange(1, 11)
    phi = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S).phi
    p = S.propagate_covariance(phi, np.zeros((6, 6)), t_out, q)
    ratio = np.diagonal(p[:, :3, :3], axis1=-2, axis2=-1) / (q**2 * t_out[:, None] ** 3 / 3)
    g = np.diag(S.acceleration_gradient(r0, D.interpolate(table, GRID_S, 0.0)[0], FULL))
    nt2 = (np.sqrt(MU / C.R_GEO_M**3) * t_out[:, None]) ** 2
    assert np.abs(ratio[0] - 1.0).max() < 1e-12  # one 10 s step from P0 = 0: exactly Q
    assert np.abs(ratio - 1.0 - g * t_out[:, None] ** 2 / 5).max() < 0.05 * nt2.max()
    assert np.abs(ratio - 1.0).max() > 0.2 * nt2.max()  # the correction is resolved


def test_propagated_covariance_is_symmetric_psd_and_equals_phi_p0_phi_t(table):
    rng = np.random.default_rng(11)
    rg, vg = geo_state()
    rl, vl = leo_state()
    r0 = np.stack([rg, rl, rg + [0.0, 3e4, 0.0]])
    v0 = np.stack([vg, vl, vg])
    t_out = np.linspace(0.0, 7200.0, 13)
    phi = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S).phi
    p0 = np.stack([random_spd(rng, 1e3, 0.1), random_spd(rng, 50.0, 0.05, rank=2),
                   np.zeros((6, 6))])  # full rank, singular, zero
    direct = phi @ p0 @ np.swapaxes(phi, -1, -2)
    p_free = S.propagate_covariance(phi, p0, t_out)
    assert np.allclose(p_free, direct, rtol=0, atol=1e-12 * np.abs(direct).max())
    # the step recursion (taken whenever q > 0) gives the same with negligible noise
    p_tiny = S.propagate_covariance(phi, p0, t_out, 1e-30)
    assert np.allclose(p_tiny, direct, rtol=0, atol=1e-10 * np.abs(direct).max())
    p = S.propagate_covariance(phi, p0, t_out, np.array([1e-4, 0.0, 1e-5]))
    for cov in (p_free, p):
        assert np.array_equal(cov, np.swapaxes(cov, -1, -2))
        w = np.linalg.eigvalsh(cov)
        assert (w >= -1e-12 * np.maximum(np.abs(w).max(axis=-1, keepdims=True), 1e-300)).all()
    # process noise only adds uncertainty: P(q) - P(0) is PSD, and q = 0 rows are unchanged
    extra = np.linalg.eigvalsh(p - p_free)
    assert (extra >= -1e-9 * np.abs(extra).max()).all()
    assert np.array_equal(p[:, 1], p_free[:, 1])


def test_propagate_covariance_rejects_bad_inputs(table):
    r0, v0 = geo_state()
    t_out = np.array([0.0, 100.0])
    phi = S.propagate_with_stm(r0, v0, t_out, table, GRID_S, FULL, DT_S).phi
    bad = np.eye(6)
    bad[0, 0] = -1.0
    with pytest.raises(COV.CovarianceError, match="cov0_6x6"):
        S.propagate_covariance(phi, bad, t_out)
    with pytest.raises(ValueError, match="q_mps2"):
        S.propagate_covariance(phi, np.eye(6), t_out, -1.0)
    with pytest.raises(ValueError, match="t_out_s"):
        S.propagate_covariance(phi, np.eye(6), [0.0, 100.0, 200.0])
    with pytest.raises(ValueError, match="monotone"):
        S.propagate_covariance(phi, np.eye(6), [100.0, 50.0])


def test_propagate_with_stm_rejects_bad_inputs(table):
    r0, v0 = geo_state()
    with pytest.raises(ValueError, match=r"t_out_s\[1\] = 15.0 s is not a whole multiple"):
        S.propagate_with_stm(r0, v0, [10.0, 15.0], table, GRID_S, FULL, DT_S)
    with pytest.raises(ValueError, match="propagation order"):
        S.propagate_with_stm(r0, v0, [20.0, 10.0], table, GRID_S, FULL, DT_S)
    with pytest.raises(ValueError, match="before t = 0"):
        S.propagate_with_stm(r0, v0, [-10.0], table, GRID_S, FULL, DT_S)
    with pytest.raises(ValueError, match="ephemeris table covers"):
        S.propagate_with_stm(r0, v0, [2 * DAY_S], table, GRID_S, FULL, DT_S)
    with pytest.raises(ValueError, match="method"):
        S.propagate_with_stm(r0, v0, [10.0], table, GRID_S, FULL, DT_S, method="rk45")
    with pytest.raises(ValueError, match="r0_m"):
        S.propagate_with_stm(r0 * np.nan, v0, [10.0], table, GRID_S, FULL, DT_S)
    # without Sun and Moon the table's span does not matter
    S.propagate_with_stm(r0, v0, [2 * DAY_S], table[:2], GRID_S, NO_GRAVITY, 900.0)


# ----------------------------------------------------------------------------- RTN
def test_rtn_covariance_round_trip_and_eigenvalues():
    rng = np.random.default_rng(5)
    r = np.stack([geo_state()[0], leo_state()[0], [3.1e6, -5.2e6, 4.4e6]])
    v = np.stack([geo_state()[1], leo_state()[1], [-4.0e3, -3.0e3, 2.0e3]])
    sp = rng.uniform(1.0, 1e3, (3, 3))
    sv = rng.uniform(1e-4, 1e-1, (3, 3))
    cov = S.rtn_covariance(sp, sv, r, v)
    back = S.covariance_to_rtn(cov, r, v)
    diag = np.zeros((3, 6, 6))
    diag[:, np.arange(6), np.arange(6)] = np.concatenate([sp, sv], axis=1) ** 2
    assert np.allclose(back, diag, rtol=0, atol=1e-12 * diag.max())
    w = np.linalg.eigvalsh(cov)
    assert np.allclose(w, np.sort(np.concatenate([sp, sv], axis=1) ** 2), rtol=1e-9)
    # the same non-rotating convention as satavoid.risk.covariance
    assert np.allclose(cov, COV.rtn_to_inertial(diag, r, v), rtol=0, atol=1e-12 * diag.max())
    # and the inertial covariance is really rotated (R, T, N are not the ECI axes)
    assert not np.allclose(cov[2], diag[2], rtol=1e-3)


def test_rotating_rtn_velocity_block_removes_the_frame_rate():
    """A neighbour on the same circular orbit, theta ahead, is at rest in the rotating RTN
    frame: its relative velocity is exactly omega x dr. rotating=True gives a zero velocity
    block for the rank-1 covariance of that offset; the non-rotating convention sees |v| theta."""
    r_geo = C.R_GEO_M
    n = np.sqrt(MU / r_geo**3)
    th = 1e-4
    r = r_geo * np.array([1.0, 0.0, 0.0])
    v = n * r_geo * np.array([0.0, 1.0, 0.0])
    dr = r_geo * np.array([np.cos(th) - 1.0, np.sin(th), 0.0])
    dv = n * r_geo * np.array([-np.sin(th), np.cos(th) - 1.0, 0.0])
    x = np.concatenate([dr, dv])
    c = np.outer(x, x)
    rot = S.covariance_to_rtn(c, r, v, rotating=True)
    fixed = S.covariance_to_rtn(c, r, v, rotating=False)
    assert np.sqrt(fixed[3:, 3:].trace()) == pytest.approx(n * r_geo * th, rel=1e-3)
    # zero up to the round-off of the cancelling terms (variance ~1e-16 of (n |dr|)^2)
    assert np.sqrt(abs(rot[3:, 3:].trace())) < 1e-6 * n * r_geo * th
    assert np.allclose(rot[:3, :3], fixed[:3, :3], rtol=1e-12)
    back = S.covariance_from_rtn(rot, r, v, rotating=True)
    assert np.allclose(back, c, rtol=0, atol=1e-9 * np.abs(c).max())


def test_rtn_helpers_reject_bad_inputs():
    r, v = geo_state()
    with pytest.raises(ValueError, match="sigma_pos_rtn_m"):
        S.rtn_covariance([1.0, -1.0, 1.0], [1.0, 1.0, 1.0], r, v)
    with pytest.raises(ValueError, match="RTN frame undefined"):
        S.rtn_covariance([1.0] * 3, [1.0] * 3, r, r)
    with pytest.raises(ValueError, match="cov_inertial"):
        S.covariance_to_rtn(np.eye(3), r, v)
