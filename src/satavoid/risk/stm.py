"""State-transition matrix (STM) of the simulator's own dynamics, covariance propagation
with process noise, and RTN <-> inertial 6x6 covariance rotations.

Everything here linearises the ONE physics core (`satavoid.astro.dynamics`): the same force
model array `fm` (Earth point mass, J2, Sun and Moon third body with the indirect term), the
same Sun/Moon node table interpolated with the same cubic Hermite, the same integrator
steps. State x = (r, v) in m, m/s (ECI, rows of (M, 3) arrays); Phi(t, 0) = dx(t) / dx(0),
(6, 6) per body, in the same units (blocks: rr [-], rv [s], vr [1/s], vv [-]).

Variational equations: Phi' = A(t) Phi, A = [[0, I], [G(r(t), t), 0]], G = da/dr the
gravity gradient (`accel_gradient_bodies`, analytic; the indirect third-body term and a held
thrust do not depend on r). They are integrated with the core's integrator on the same
steps: for RK4 the four stage Jacobians are evaluated at the core's four stage states and
times (t, t + dt/2, t + dt/2, t + dt), for semi-implicit Euler at (r_n, t_n). Applying an
explicit Runge-Kutta scheme to the state and its variational equations together gives
exactly the derivative of the discrete step map, so Phi is the Jacobian of what
`dynamics.propagate` computes (checked against its finite differences), not of the
continuous flow (the two differ at the integrator's truncation-error level).

Numba caching: numba's on-disk cache is invalidated only when the function's own source
file changes, not when a callee in another file does, so a cached kernel here that called
the core's kernels could keep a stale copy of `dynamics.py` after an edit (a silently wrong
trajectory). So no kernel here calls into dynamics.py: the step loop is Python, like
`dynamics.propagate`'s, calling the core's own (cached) kernels for the state and the
stage accelerations, and this module's self-contained (cached) kernels for Phi.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from satavoid.astro import dynamics as D
from satavoid.risk.covariance import check_covariance, rtn_frame

# Output times must be multiples of dt_s to this relative tolerance (t / dt is rounded).
STEP_MULTIPLE_RTOL = 1e-9


# ----------------------------------------------------------------------------- Jacobian
@njit(cache=True)
def _grad_accel(x, y, z, fm, sx, sy, sz, mx, my, mz):
    """d a / d r of `dynamics._accel` at (x, y, z): the symmetric 3x3 gradient as its six
    entries (xx, yy, zz, xy, xz, yz), 1/s^2. Same switches as the core: J2 if fm[1] != 0,
    Sun if fm[3] != 0, Moon if fm[4] != 0 (the indirect term s/|s|^3 is constant in r)."""
    mu = fm[0]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    ir2 = 1.0 / r2
    ir3 = ir2 / r
    # point mass: mu / r^3 (3 r r^T / r^2 - I)
    c = mu * ir3
    c3 = 3.0 * c * ir2
    gxx = c3 * x * x - c
    gyy = c3 * y * y - c
    gzz = c3 * z * z - c
    gxy = c3 * x * y
    gxz = c3 * x * z
    gyz = c3 * y * z
    if fm[1] != 0.0:
        # a = k [x P, y P, z Q], k = 1.5 J2 mu Re^2, P = 5 z^2/r^7 - 1/r^5, Q = 5 z^2/r^7 - 3/r^5
        k = 1.5 * fm[1] * mu * fm[2] * fm[2]
        ir5 = ir3 * ir2
        ir7 = ir5 * ir2
        ir9 = ir7 * ir2
        z2 = z * z
        zr9 = 35.0 * z2 * ir9
        p = 5.0 * z2 * ir7 - ir5
        q = 5.0 * z2 * ir7 - 3.0 * ir5
        a = 5.0 * ir7 - zr9  # dP/dx / x = dP/dy / y
        b = 15.0 * ir7 - zr9  # d(aux)/dz / (x z) = d(a_y)/dz / (y z)
        gxx += k * (p + x * x * a)
        gyy += k * (p + y * y * a)
        gzz += k * (q + z2 * (25.0 * ir7 - zr9))
        gxy += k * x * y * a
        gxz += k * x * z * b
        gyz += k * y * z * b
    for j in range(2):
        mub = fm[3 + j]
        if mub == 0.0:
            continue
        if j == 0:
            dx, dy, dz = sx - x, sy - y, sz - z
        else:
            dx, dy, dz = mx - x, my - y, mz - z
        # d/dr of mu_b (s - r)/|s - r|^3 = mu_b / d^3 (3 d d^T / d^2 - I), d = s - r
        d2 = dx * dx + dy * dy + dz * dz
        id2 = 1.0 / d2
        cb = mub * id2 / np.sqrt(d2)
        cb3 = 3.0 * cb * id2
        gxx += cb3 * dx * dx - cb
        gyy += cb3 * dy * dy - cb
        gzz += cb3 * dz * dz - cb
        gxy += cb3 * dx * dy
        gxz += cb3 * dx * dz
        gyz += cb3 * dy * dz
    return gxx, gyy, gzz, gxy, gxz, gyz


@njit(cache=True)
def accel_gradient_bodies(r, owner, ephem, fm, out):
    """d a / d r (M, 3, 3) of every body, the arguments of `dynamics.accel_bodies`:
    r (M, 3), owner (M,) episode of each body, ephem (B, 12) Sun/Moon states per episode,
    fm the force-model array; out (M, 3, 3), 1/s^2, symmetric (a gradient of a potential)."""
    for m in range(r.shape[0]):
        e = ephem[owner[m]]
        gxx, gyy, gzz, gxy, gxz, gyz = _grad_accel(
            r[m, 0], r[m, 1], r[m, 2], fm, e[0], e[1], e[2], e[6], e[7], e[8]
        )
        out[m, 0, 0] = gxx
        out[m, 1, 1] = gyy
        out[m, 2, 2] = gzz
        out[m, 0, 1] = gxy
        out[m, 1, 0] = gxy
        out[m, 0, 2] = gxz
        out[m, 2, 0] = gxz
        out[m, 1, 2] = gyz
        out[m, 2, 1] = gyz


def _force_model_array(fm, name: str = "fm") -> np.ndarray:
    f = np.ascontiguousarray(np.asarray(fm, dtype=float))
    if f.shape != (5,) or not np.isfinite(f).all():
        raise ValueError(
            f"{name} must be the 5 finite force-model coefficients of "
            f"dynamics.force_model, got shape {f.shape}: {f}"
        )
    return f


def acceleration_gradient(r_m, ephem, fm) -> np.ndarray:
    """d a / d r (..., 3, 3) [1/s^2] for positions r_m (..., 3) with Sun/Moon states ephem
    (12,) (a row of `dynamics.interpolate`), the Jacobian of `dynamics.acceleration`."""
    r = np.asarray(r_m, dtype=float)
    if r.shape[-1:] != (3,):
        raise ValueError(f"r_m must have shape (..., 3), got {r.shape}")
    e = np.asarray(ephem, dtype=float).reshape(-1)
    if e.shape != (12,):
        raise ValueError(f"ephem must hold the 12 Sun/Moon state components, got {e.size}")
    flat = np.ascontiguousarray(r.reshape(-1, 3))
    out = np.empty((len(flat), 3, 3))
    accel_gradient_bodies(
        flat, np.zeros(len(flat), np.int64), e.reshape(1, 12), _force_model_array(fm), out
    )
    return out.reshape(r.shape + (3,))


# ----------------------------------------------------------------------------- STM kernel
@njit(cache=True)
def _symv(g, px, py, pz):
    """G p for the six-entry symmetric G of `_grad_accel`."""
    return (
        g[0] * px + g[3] * py + g[4] * pz,
        g[3] * px + g[1] * py + g[5] * pz,
        g[4] * px + g[5] * py + g[2] * pz,
    )


@njit(cache=True)
def _set_grad(g, row, vals):
    for i in range(6):
        g[row, i] = vals[i]


@njit(cache=True)
def _stm_step_rk4(phi, r1, r2, r3, r4, ephem, gfm, dt):
    """Advance Phi (M, 6, 6) in place over one RK4 step of the core: r1..r4 (M, 3) are the
    core's four stage positions (r_n, r_n + h v_n, r_n + h v_2, r_n + dt v_3), ephem (3, 12)
    the Sun/Moon states at t, t + dt/2, t + dt; RK4 on (pr' = pv, pv' = G pr)."""
    h = 0.5 * dt
    c = dt / 6.0
    g = np.empty((4, 6))
    for m in range(phi.shape[0]):
        for s in range(4):
            p = r1 if s == 0 else r2 if s == 1 else r3 if s == 2 else r4
            e = ephem[0 if s == 0 else 1 if s < 3 else 2]
            _set_grad(
                g,
                s,
                _grad_accel(p[m, 0], p[m, 1], p[m, 2], gfm, e[0], e[1], e[2], e[6], e[7], e[8]),
            )
        g1 = g[0]
        g2 = g[1]
        g3 = g[2]
        g4 = g[3]
        f = phi[m]
        for j in range(6):  # column j: d(r, v) / d x0_j
            prx, pry, prz = f[0, j], f[1, j], f[2, j]
            pvx, pvy, pvz = f[3, j], f[4, j], f[5, j]
            k1x, k1y, k1z = _symv(g1, prx, pry, prz)
            r2x, r2y, r2z = prx + h * pvx, pry + h * pvy, prz + h * pvz
            v2x, v2y, v2z = pvx + h * k1x, pvy + h * k1y, pvz + h * k1z
            k2x, k2y, k2z = _symv(g2, r2x, r2y, r2z)
            r3x, r3y, r3z = prx + h * v2x, pry + h * v2y, prz + h * v2z
            v3x, v3y, v3z = pvx + h * k2x, pvy + h * k2y, pvz + h * k2z
            k3x, k3y, k3z = _symv(g3, r3x, r3y, r3z)
            r4x, r4y, r4z = prx + dt * v3x, pry + dt * v3y, prz + dt * v3z
            v4x, v4y, v4z = pvx + dt * k3x, pvy + dt * k3y, pvz + dt * k3z
            k4x, k4y, k4z = _symv(g4, r4x, r4y, r4z)
            f[0, j] = prx + c * (pvx + 2 * v2x + 2 * v3x + v4x)
            f[1, j] = pry + c * (pvy + 2 * v2y + 2 * v3y + v4y)
            f[2, j] = prz + c * (pvz + 2 * v2z + 2 * v3z + v4z)
            f[3, j] = pvx + c * (k1x + 2 * k2x + 2 * k3x + k4x)
            f[4, j] = pvy + c * (k1y + 2 * k2y + 2 * k3y + k4y)
            f[5, j] = pvz + c * (k1z + 2 * k2z + 2 * k3z + k4z)


@njit(cache=True)
def _stm_step_euler(phi, r, ephem, gfm, dt):
    """Semi-implicit Euler of the core (v' = v + a(r_n, t_n) dt, r' = r + v' dt),
    linearised: Phi (M, 6, 6) in place, r (M, 3) = r_n, ephem (>= 1, 12) row 0 at t_n."""
    g = np.empty((1, 6))
    e = ephem[0]
    for m in range(phi.shape[0]):
        _set_grad(
            g, 0, _grad_accel(r[m, 0], r[m, 1], r[m, 2], gfm, e[0], e[1], e[2], e[6], e[7], e[8])
        )
        g1 = g[0]
        f = phi[m]
        for j in range(6):
            kx, ky, kz = _symv(g1, f[0, j], f[1, j], f[2, j])
            pvx = f[3, j] + dt * kx
            pvy = f[4, j] + dt * ky
            pvz = f[5, j] + dt * kz
            f[3, j] = pvx
            f[4, j] = pvy
            f[5, j] = pvz
            f[0, j] += dt * pvx
            f[1, j] += dt * pvy
            f[2, j] += dt * pvz


def _stm_run(r, v, n_out, dt, table, grid_s, fm, gfm, code, r_out, v_out, phi_out):
    """Propagate r, v (M, 3) in place with `dynamics.advance` (the core itself, driven as
    `dynamics.propagate` drives it: identical trajectory) and Phi alongside; write the state
    and Phi after n_out[k] steps (non-decreasing) into r_out[k], v_out[k], phi_out[k].

    A Python step loop like `dynamics.propagate`'s, on purpose: a numba kernel calling the
    core's kernels could not be cached safely, since numba's cache does not notice when a
    callee in another file (dynamics.py) changes; the kernels here are self-contained."""
    M = r.shape[0]
    K = len(n_out)
    owner = np.zeros(M, np.int64)
    acc = np.zeros((M, 3))
    t = np.zeros(1)
    tables = np.ascontiguousarray(table[None])
    tables3 = np.ascontiguousarray(np.broadcast_to(table, (3,) + table.shape))
    t3 = np.empty(3)
    ephem = np.empty((3, 12))
    a = np.empty((M, 3))
    phi = np.zeros((M, 6, 6))
    phi[:, np.arange(6), np.arange(6)] = 1.0
    h = 0.5 * dt
    k = 0
    step = 0
    while True:
        while k < K and n_out[k] == step:
            r_out[k] = r
            v_out[k] = v
            phi_out[k] = phi
            k += 1
        if k >= K:
            break
        # the core's stage times and Sun/Moon interpolation (as in `dynamics.advance`)
        t3[0] = t[0]
        t3[1] = t[0] + 0.5 * dt
        t3[2] = t[0] + dt
        D.interpolate_tables(tables3, grid_s, t3, ephem)
        if code == D.RK4:
            # the core's stage positions (thrust-free): r2 = r + h v, r3 = r + h (v + h a1),
            # r4 = r + dt (v + h a2), a_i the core's `_accel` at stage i
            D.accel_bodies(r, owner, ephem[0:1], fm, a)
            r2 = r + h * v
            r3 = r + h * (v + h * a)
            D.accel_bodies(r2, owner, ephem[1:2], fm, a)
            r4 = r + dt * (v + h * a)
            _stm_step_rk4(phi, r, r2, r3, r4, ephem, gfm, dt)
        else:
            _stm_step_euler(phi, r, ephem, gfm, dt)
        D.advance(r, v, owner, t, acc, dt, tables, grid_s, fm, code)
        t[0] += dt  # as `dynamics.propagate` accumulates it
        step += 1


# ----------------------------------------------------------------------------- STM API
class StmTrajectory(NamedTuple):
    """Output of `propagate_with_stm` (unpacks as r, v, phi)."""

    r_m: np.ndarray  # (K, ..., 3) positions at the output times
    v_mps: np.ndarray  # (K, ..., 3) velocities
    phi: np.ndarray  # (K, ..., 6, 6) Phi(t_k, 0) = d(r, v)(t_k) / d(r, v)(0)


def output_steps(t_out_s, dt_s: float) -> np.ndarray:
    """Integration step counts n_k = t_k / dt_s of output times (K,), checked: finite, whole
    multiples of dt_s (to STEP_MULTIPLE_RTOL), on the side of t = 0 that dt_s points to
    (n_k >= 0) and in order (non-decreasing n_k). ValueError naming t_out_s otherwise."""
    t = np.atleast_1d(np.asarray(t_out_s, dtype=float))
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t_out_s must be a non-empty 1-D array of times, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError(f"t_out_s contains NaN or inf at {np.flatnonzero(~np.isfinite(t))[:5]}")
    x = t / dt_s
    n = np.rint(x)
    bad = np.abs(x - n) > STEP_MULTIPLE_RTOL * np.maximum(1.0, np.abs(x))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"t_out_s[{i}] = {t[i]!r} s is not a whole multiple of the "
            f"integration step dt_s = {dt_s!r} s"
        )
    if (n < 0).any():
        i = int(np.flatnonzero(n < 0)[0])
        raise ValueError(
            f"t_out_s[{i}] = {t[i]!r} s lies before t = 0 in the direction of "
            f"dt_s = {dt_s!r} s (propagation starts at t = 0)"
        )
    if (np.diff(n) < 0).any():
        i = int(np.flatnonzero(np.diff(n) < 0)[0]) + 1
        raise ValueError(
            f"t_out_s must be in propagation order: t_out_s[{i}] = {t[i]!r} s "
            f"comes after t_out_s[{i - 1}] = {t[i - 1]!r} s"
        )
    return n.astype(np.int64)


def propagate_with_stm(
    r0_m,
    v0_mps,
    t_out_s,
    table,
    grid_s: float,
    fm,
    dt_s: float,
    method: str = "rk4",
    jacobian_fm=None,
) -> StmTrajectory:
    """Propagate bodies of one episode from t = 0 with the core and their STM alongside.

    r0_m, v0_mps: (..., 3) initial ECI states (SI). t_out_s: (K,) output times, whole
    multiples of dt_s in propagation order (0 allowed: Phi = I). table, grid_s: the episode's
    Sun/Moon node table (`ephemeris.ephemeris_table`) and its spacing; it must cover every
    stage time when the Sun or Moon is on (the core would silently extrapolate). fm: the
    force model (`dynamics.force_model[_from]`), dt_s the integration step
    (`physics.integration_step_s`), method "rk4" or "semi_implicit_euler" (`physics.
    integrator`). No thrust (the bodies coast; a held thrust would not change G anyway).

    Returns StmTrajectory(r_m (K, ..., 3), v_mps (K, ..., 3), phi (K, ..., 6, 6)): the
    trajectory is bit-identical to `dynamics.propagate(r0, v0, dt_s, n_k, ...)` (it is the
    core's `advance`), phi = Phi(t_k, 0), the Jacobian of that discrete propagation.
    jacobian_fm: force model used for G only (default fm); a reduced model drops terms from
    the variational equations (Phi is then no longer the exact derivative: for studies).
    """
    if method not in D.METHODS:
        raise ValueError(f"method must be one of {sorted(D.METHODS)}, got {method!r}")
    dt = float(dt_s)
    if not np.isfinite(dt) or dt == 0.0:
        raise ValueError(f"dt_s must be finite and non-zero, got {dt_s!r}")
    grid = float(grid_s)
    if not np.isfinite(grid) or grid <= 0.0:
        raise ValueError(f"grid_s must be finite and > 0, got {grid_s!r}")
    f = _force_model_array(fm)
    gf = f if jacobian_fm is None else _force_model_array(jacobian_fm, "jacobian_fm")
    r0 = np.asarray(r0_m, dtype=float)
    v0 = np.asarray(v0_mps, dtype=float)
    if r0.shape[-1:] != (3,) or r0.shape != v0.shape:
        raise ValueError(
            f"r0_m and v0_mps must have the same shape (..., 3), got {r0.shape} and {v0.shape}"
        )
    for arr, nm in ((r0, "r0_m"), (v0, "v0_mps")):
        if not np.isfinite(arr).all():
            raise ValueError(f"{nm} contains NaN or inf")
    tab = np.asarray(table, dtype=float)
    if tab.ndim != 2 or tab.shape[1] != 12 or tab.shape[0] < 2:
        raise ValueError(f"table must be a (K >= 2, 12) Sun/Moon node table, got {tab.shape}")
    n_out = output_steps(t_out_s, dt)
    if f[3] != 0.0 or f[4] != 0.0:
        t_end = int(n_out[-1]) * dt
        lo, hi = min(0.0, t_end), max(0.0, t_end)
        cover = (tab.shape[0] - 1) * grid
        if lo < 0.0 or hi > cover * (1.0 + 1e-12):
            raise ValueError(
                f"the ephemeris table covers elapsed times [0, {cover:g}] s but "
                f"the propagation spans [{lo:g}, {hi:g}] s (t_out_s, dt_s)"
            )
    shape = r0.shape
    r = np.array(r0.reshape(-1, 3))
    v = np.array(v0.reshape(-1, 3))
    K, M = len(n_out), len(r)
    r_out = np.empty((K, M, 3))
    v_out = np.empty((K, M, 3))
    phi_out = np.empty((K, M, 6, 6))
    _stm_run(
        r,
        v,
        n_out,
        dt,
        np.ascontiguousarray(tab),
        grid,
        f,
        gf,
        D.METHODS[method],
        r_out,
        v_out,
        phi_out,
    )
    return StmTrajectory(
        r_out.reshape((K,) + shape),
        v_out.reshape((K,) + shape),
        phi_out.reshape((K,) + shape[:-1] + (6, 6)),
    )


# ----------------------------------------------------------------------------- covariance
def white_noise_acceleration_q(dt_s, q_mps2) -> np.ndarray:
    """Discrete process noise (..., 6, 6) over a step dt_s (signed: backwards allowed) of an
    isotropic white acceleration noise with spectral density q^2 [m^2/s^3] per ECI axis,
    without gravity over the step (the double integrator):

        Q = q^2 [[|dt|^3/3 I, dt |dt|/2 I], [dt |dt|/2 I, |dt| I]]

    exact for free motion; with gravity its error is O((n dt)^2) relative, n the mean
    motion, so keep the steps short against 1/n (GEO: 13,700 s, LEO ~900 s)."""
    d = np.asarray(dt_s, dtype=float)
    q2 = np.asarray(q_mps2, dtype=float) ** 2
    a = np.abs(d)
    rr = q2 * a**3 / 3.0
    rv = q2 * d * a / 2.0
    vv = q2 * a
    shape = np.broadcast_shapes(np.shape(rr), np.shape(rv))
    out = np.zeros(shape + (6, 6))
    i = np.arange(3)
    out[..., i, i] = rr[..., None]
    out[..., i, i + 3] = rv[..., None]
    out[..., i + 3, i] = rv[..., None]
    out[..., i + 3, i + 3] = vv[..., None]
    return out


def _symmetrise(p: np.ndarray) -> np.ndarray:
    return 0.5 * (p + np.swapaxes(p, -1, -2))


@njit(cache=True)
def _lu6(a, piv):
    """In-place LU factorisation with partial pivoting of a (6, 6) (rows swapped whole);
    False if a pivot is zero or not finite."""
    for c in range(6):
        p = c
        best = abs(a[c, c])
        for i in range(c + 1, 6):
            if abs(a[i, c]) > best:
                best = abs(a[i, c])
                p = i
        if not (best > 0.0 and best < np.inf):
            return False
        piv[c] = p
        if p != c:
            for j in range(6):
                a[c, j], a[p, j] = a[p, j], a[c, j]
        for i in range(c + 1, 6):
            a[i, c] /= a[c, c]
            f = a[i, c]
            for j in range(c + 1, 6):
                a[i, j] -= f * a[c, j]
    return True


@njit(cache=True)
def _lu6_solve(a, piv, b):
    """Solve in place for b (6,) with the factors of `_lu6`."""
    for c in range(6):
        p = piv[c]
        if p != c:
            b[c], b[p] = b[p], b[c]
    for i in range(6):
        for j in range(i):
            b[i] -= a[i, j] * b[j]
    for i in range(5, -1, -1):
        for j in range(i + 1, 6):
            b[i] -= a[i, j] * b[j]
        b[i] /= a[i, i]


@njit(cache=True)
def _covariance_kernel(phi, p0, steps, q2, out):
    """out[k, m] = P(t_k) of body m by the step recursion of `propagate_covariance`;
    phi (K, M, 6, 6), p0 (M, 6, 6), steps (K,) = t_k - t_{k-1} (t_{-1} = 0), q2 (M,) = q^2.
    Without noise (q2[m] = 0) the direct P = Phi P0 Phi^T (the same in exact arithmetic).
    Returns -1, or k * M + m for the first singular phi[k, m] (only solved when q2 > 0)."""
    K, M = phi.shape[0], phi.shape[1]
    a = np.empty((6, 6))
    piv = np.empty(6, np.int64)
    b = np.empty(6)
    x = np.empty((6, 6))
    xp = np.empty((6, 6))
    p = np.empty((6, 6))
    for m in range(M):
        p[:, :] = p0[m]
        for k in range(K):
            if q2[m] == 0.0:  # no process noise: P(t_k) = Phi(t_k, 0) P0 Phi(t_k, 0)^T
                p[:, :] = p0[m]
                x[:, :] = phi[k, m]
            elif k == 0:
                x[:, :] = phi[0, m]
            else:
                # Phi_k = Phi(t_k, 0) Phi(t_{k-1}, 0)^{-1}: Phi(t_{k-1})^T Phi_k^T = Phi(t_k)^T
                for i in range(6):
                    for j in range(6):
                        a[i, j] = phi[k - 1, m, j, i]
                if not _lu6(a, piv):
                    return (k - 1) * M + m
                for j in range(6):
                    for i in range(6):
                        b[i] = phi[k, m, j, i]  # column j of Phi(t_k)^T
                    _lu6_solve(a, piv, b)
                    for i in range(6):
                        x[j, i] = b[i]  # column j of Phi_k^T = row j of Phi_k
            for i in range(6):  # xp = Phi_k P
                for j in range(6):
                    acc = 0.0
                    for l in range(6):
                        acc += x[i, l] * p[l, j]
                    xp[i, j] = acc
            for i in range(6):  # P = xp Phi_k^T
                for j in range(6):
                    acc = 0.0
                    for l in range(6):
                        acc += xp[i, l] * x[j, l]
                    p[i, j] = acc
            d = steps[k]
            if d != 0.0 and q2[m] != 0.0:
                ad = abs(d)
                rr = q2[m] * ad * ad * ad / 3.0
                rv = q2[m] * d * ad / 2.0
                vv = q2[m] * ad
                for i in range(3):
                    p[i, i] += rr
                    p[i, i + 3] += rv
                    p[i + 3, i] += rv
                    p[i + 3, i + 3] += vv
            for i in range(6):
                for j in range(i + 1, 6):
                    s = 0.5 * (p[i, j] + p[j, i])
                    p[i, j] = s
                    p[j, i] = s
            out[k, m] = p
    return -1


def propagate_covariance(phi, cov0_6x6, t_out_s, q_mps2=0.0) -> np.ndarray:
    """Covariance of the state at the output times of `propagate_with_stm`.

    phi: (K, ..., 6, 6) Phi(t_k, 0) at t_out_s (K,) (monotone, from t = 0, as returned by
    `propagate_with_stm`). cov0_6x6: (..., 6, 6) or (6, 6) covariance of (r, v) at t = 0
    (ECI, m^2, m^2/s, m^2/s^2; checked finite, symmetric, PSD). q_mps2: scalar or (...,)
    per body, the amplitude q >= 0 of an isotropic white acceleration noise of spectral
    density q^2 [m^2/s^3] per axis (0: no process noise).

    Linear (first-order) propagation, step by step over the output intervals:

        P_{k+1} = Phi_k P_k Phi_k^T + Q_k,   Phi_k = Phi(t_{k+1}, t_k)
                = Phi(t_{k+1}, 0) Phi(t_k, 0)^{-1}  (a linear solve),

    starting from P0 at t = 0, Q_k = `white_noise_acceleration_q(t_{k+1} - t_k, q)` (noise
    over an interval transported by the dynamics between output times, but with the free
    motion model inside it: output intervals must be short against 1/n, e.g. the control
    interval). With q = 0 this is P(t_k) = Phi P0 Phi^T, computed so directly. Each P is
    symmetrised; it is PSD up to round-off. Returns (K, ..., 6, 6). Numba kernel (6x6 LU
    with partial pivoting per step and body).
    """
    ph = np.asarray(phi, dtype=float)
    t = np.atleast_1d(np.asarray(t_out_s, dtype=float))
    if ph.ndim < 3 or ph.shape[-2:] != (6, 6):
        raise ValueError(f"phi must have shape (K, ..., 6, 6), got {ph.shape}")
    if t.ndim != 1 or len(t) != ph.shape[0]:
        raise ValueError(f"t_out_s must have one time per phi row: {t.shape} vs phi {ph.shape}")
    if not (np.isfinite(ph).all() and np.isfinite(t).all()):
        raise ValueError("phi and t_out_s must be finite")
    steps = np.diff(np.concatenate([[0.0], t]))
    if not ((steps >= 0).all() or (steps <= 0).all()):
        raise ValueError(
            f"t_out_s must be monotone from t = 0 (all forward or all backward): got {t[:8]}"
        )
    body = ph.shape[1:-2]
    cov0 = check_covariance(cov0_6x6, "initial", "cov0_6x6", size=6)
    try:
        p = np.broadcast_to(cov0, body + (6, 6)).copy()
    except ValueError:
        raise ValueError(
            f"cov0_6x6 {cov0.shape} does not broadcast to the bodies of phi {body}"
        ) from None
    q = np.asarray(q_mps2, dtype=float)
    if not np.isfinite(q).all() or (q < 0).any():
        raise ValueError(f"q_mps2 must be finite and >= 0, got {q_mps2!r}")
    try:
        q = np.broadcast_to(q, body)
    except ValueError:
        raise ValueError(
            f"q_mps2 {q.shape} does not broadcast to the bodies of phi {body}"
        ) from None
    K = ph.shape[0]
    M = int(np.prod(body, dtype=np.int64))
    out = np.empty((K, M, 6, 6))
    bad = _covariance_kernel(
        np.ascontiguousarray(ph.reshape(K, M, 6, 6)),
        np.ascontiguousarray(p.reshape(M, 6, 6)),
        np.ascontiguousarray(steps),
        np.ascontiguousarray(q.reshape(M) ** 2),
        out,
    )
    if bad >= 0:
        raise ValueError(
            f"phi[{bad // M}] is singular for body {bad % M} (flat index): not a "
            "state-transition matrix"
        )
    return out.reshape(ph.shape)


# ----------------------------------------------------------------------------- RTN helpers
def _rtn_matrices(r_m, v_mps, rotating: bool):
    """(T, T^{-1}) (..., 6, 6) with x_rtn = T x_inertial for a relative state x = (dr, dv)
    at the object (r, v): the core's RTN basis B (`dynamics.rtn_basis`, rows R, T, N)."""
    r = np.asarray(r_m, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    b = rtn_frame(r, v)  # checked: finite, r != 0, r not parallel to v
    h = np.cross(r, v)
    rn2 = np.sum(r * r, axis=-1)
    bt = np.swapaxes(b, -1, -2)
    shape = b.shape[:-2]
    t = np.zeros(shape + (6, 6))
    ti = np.zeros(shape + (6, 6))
    t[..., :3, :3] = b
    t[..., 3:, 3:] = b
    ti[..., :3, :3] = bt
    ti[..., 3:, 3:] = bt
    if rotating:
        # frame rate omega = (r x v) / |r|^2; d(rtn)/dt = B (dv - omega x dr)
        w = h / rn2[..., None]
        om = np.zeros(shape + (3, 3))
        om[..., 0, 1], om[..., 0, 2] = -w[..., 2], w[..., 1]
        om[..., 1, 0], om[..., 1, 2] = w[..., 2], -w[..., 0]
        om[..., 2, 0], om[..., 2, 1] = -w[..., 1], w[..., 0]
        t[..., 3:, :3] = -b @ om
        ti[..., 3:, :3] = om @ bt
    return t, ti


def covariance_to_rtn(cov_inertial, r_m, v_mps, rotating: bool = False) -> np.ndarray:
    """A 6x6 ECI covariance (..., 6, 6) of the object at (r_m, v_mps) in its RTN frame:
    C_rtn = T C T^T.

    rotating=False (default): T = diag(B, B), both the position and the velocity deviations
    are resolved on the instantaneous RTN axes, without the frame's rotation rate. This is
    the CCSDS CDM convention as used in conjunction assessment practice (CDM covariances
    CR_R ... CNDOT_NDOT; NASA CARA's RIC<->ECI conversions do the same) and that of
    `satavoid.risk.covariance`, so it is the one to read or write CDMs with; it is an
    orthogonal similarity, so eigenvalues are kept. rotating=True: the velocity block is the
    rate of change seen in the rotating frame, B (dv - omega x dr), omega = (r x v)/|r|^2
    (the Hill / Clohessy-Wiltshire relative velocity); not orthogonal."""
    c = np.asarray(cov_inertial, dtype=float)
    if c.shape[-2:] != (6, 6):
        raise ValueError(f"cov_inertial must have shape (..., 6, 6), got {c.shape}")
    t, _ = _rtn_matrices(r_m, v_mps, rotating)
    return _symmetrise(t @ c @ np.swapaxes(t, -1, -2))


def covariance_from_rtn(cov_rtn, r_m, v_mps, rotating: bool = False) -> np.ndarray:
    """Inverse of `covariance_to_rtn`: C = T^{-1} C_rtn T^{-T} (same convention flag)."""
    c = np.asarray(cov_rtn, dtype=float)
    if c.shape[-2:] != (6, 6):
        raise ValueError(f"cov_rtn must have shape (..., 6, 6), got {c.shape}")
    _, ti = _rtn_matrices(r_m, v_mps, rotating)
    return _symmetrise(ti @ c @ np.swapaxes(ti, -1, -2))


def rtn_covariance(
    sigma_pos_rtn_m, sigma_vel_rtn_mps, r_m, v_mps, rotating: bool = False
) -> np.ndarray:
    """6x6 ECI covariance (..., 6, 6) of a diagonal RTN covariance diag(sigma_pos^2,
    sigma_vel^2) (sigmas (3,) or (..., 3), >= 0, m and m/s, R/T/N order) at the state
    (r_m, v_mps) (..., 3). Non-rotating RTN axes by default (see `covariance_to_rtn`)."""
    sp = np.asarray(sigma_pos_rtn_m, dtype=float)
    sv = np.asarray(sigma_vel_rtn_mps, dtype=float)
    for arr, nm in ((sp, "sigma_pos_rtn_m"), (sv, "sigma_vel_rtn_mps")):
        if arr.shape[-1:] != (3,):
            raise ValueError(f"{nm} must have shape (3,) or (..., 3), got {arr.shape}")
        if not np.isfinite(arr).all() or (arr < 0).any():
            raise ValueError(f"{nm} must be finite and >= 0, got {arr}")
    s = np.concatenate(np.broadcast_arrays(sp, sv), axis=-1)
    diag = np.zeros(s.shape + (6,))
    i = np.arange(6)
    diag[..., i, i] = s**2
    return covariance_from_rtn(diag, r_m, v_mps, rotating)
