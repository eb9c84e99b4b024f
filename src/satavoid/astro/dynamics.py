"""The one physics core: force model (paper Eq. 2 + J2), integrators, thrust and fuel.

Every front-end (scenario generator, batched env, evaluator, optimal planner, benchmarks)
calls these functions; nothing else implements the equations of motion.

Layout: bodies are rows of `r`, `v` (shape (M, 3), SI). `owner[m]` says which episode body
m belongs to; episode b has its own elapsed time `t[b]` and Sun/Moon node table
`tables[b]` (see `ephemeris.py`). Acceleration of a body, ECI (GCRS):

    a = -mu r/|r|^3                                   (Earth point mass)
        + a_J2(r)                                      (oblateness, switchable)
        + sum_{Sun, Moon} mu_b [(s - r)/|s - r|^3 - s/|s|^3]   (third body, indirect term)
        + a_thrust                                     (held over the step)
"""

from __future__ import annotations

import numpy as np
from numba import njit

from satavoid.astro import constants as C

RK4 = 0
SEMI_IMPLICIT_EULER = 1
METHODS = {"rk4": RK4, "semi_implicit_euler": SEMI_IMPLICIT_EULER}


def force_model(j2: bool = True, sun: bool = True, moon: bool = True) -> np.ndarray:
    """Force-model coefficients as the float array the kernels take."""
    return np.array(
        [
            C.MU_EARTH_M3PS2,
            C.J2_EARTH if j2 else 0.0,
            C.R_EARTH_M,
            C.MU_SUN_M3PS2 if sun else 0.0,
            C.MU_MOON_M3PS2 if moon else 0.0,
        ]
    )


def force_model_from(physics) -> np.ndarray:
    """Force model from a `PhysicsConfig`."""
    return force_model(physics.j2, physics.sun, physics.moon)


# ----------------------------------------------------------------------------- kernels
@njit(cache=True)
def _hermite_row(table, grid_s, t, out):
    """Cubic Hermite interpolation of one (K, 12) node table at elapsed time t."""
    K = table.shape[0]
    k = int(np.floor(t / grid_s))
    if k < 0:
        k = 0
    if k > K - 2:
        k = K - 2
    s = (t - k * grid_s) / grid_s
    s2 = s * s
    s3 = s2 * s
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = (s3 - 2 * s2 + s) * grid_s
    h01 = -2 * s3 + 3 * s2
    h11 = (s3 - s2) * grid_s
    d00 = (6 * s2 - 6 * s) / grid_s
    d10 = 3 * s2 - 4 * s + 1
    d01 = (-6 * s2 + 6 * s) / grid_s
    d11 = 3 * s2 - 2 * s
    for b in (0, 6):
        for i in range(3):
            r0 = table[k, b + i]
            v0 = table[k, b + 3 + i]
            r1 = table[k + 1, b + i]
            v1 = table[k + 1, b + 3 + i]
            out[b + i] = h00 * r0 + h10 * v0 + h01 * r1 + h11 * v1
            out[b + 3 + i] = d00 * r0 + d10 * v0 + d01 * r1 + d11 * v1


@njit(cache=True)
def interpolate_tables(tables, grid_s, t, out):
    """out[b] = Hermite(tables[b]) at t[b]; tables (B, K, 12), t (B,), out (B, 12)."""
    for b in range(tables.shape[0]):
        _hermite_row(tables[b], grid_s, t[b], out[b])


@njit(cache=True)
def _accel(x, y, z, fm, sx, sy, sz, mx, my, mz):
    mu = fm[0]
    r2 = x * x + y * y + z * z
    r = np.sqrt(r2)
    inv_r3 = 1.0 / (r2 * r)
    ax = -mu * x * inv_r3
    ay = -mu * y * inv_r3
    az = -mu * z * inv_r3
    if fm[1] != 0.0:
        f = 1.5 * fm[1] * mu * fm[2] * fm[2] / (r2 * r2 * r)
        zz = 5.0 * z * z / r2
        ax += f * x * (zz - 1.0)
        ay += f * y * (zz - 1.0)
        az += f * z * (zz - 3.0)
    if fm[3] != 0.0:
        dx = sx - x
        dy = sy - y
        dz = sz - z
        d2 = dx * dx + dy * dy + dz * dz
        id3 = 1.0 / (d2 * np.sqrt(d2))
        s2 = sx * sx + sy * sy + sz * sz
        is3 = 1.0 / (s2 * np.sqrt(s2))
        ax += fm[3] * (dx * id3 - sx * is3)
        ay += fm[3] * (dy * id3 - sy * is3)
        az += fm[3] * (dz * id3 - sz * is3)
    if fm[4] != 0.0:
        dx = mx - x
        dy = my - y
        dz = mz - z
        d2 = dx * dx + dy * dy + dz * dz
        id3 = 1.0 / (d2 * np.sqrt(d2))
        s2 = mx * mx + my * my + mz * mz
        is3 = 1.0 / (s2 * np.sqrt(s2))
        ax += fm[4] * (dx * id3 - mx * is3)
        ay += fm[4] * (dy * id3 - my * is3)
        az += fm[4] * (dz * id3 - mz * is3)
    return ax, ay, az


@njit(cache=True)
def accel_bodies(r, owner, ephem, fm, out):
    """Gravitational acceleration of every body; ephem (B, 12) Sun/Moon states per episode."""
    for m in range(r.shape[0]):
        e = ephem[owner[m]]
        ax, ay, az = _accel(r[m, 0], r[m, 1], r[m, 2], fm, e[0], e[1], e[2], e[6], e[7], e[8])
        out[m, 0] = ax
        out[m, 1] = ay
        out[m, 2] = az


@njit(cache=True)
def advance(r, v, owner, t, acc, dt, tables, grid_s, fm, method):
    """Advance every body by one integration step dt (may be negative), in place.

    r, v: (M, 3); owner: (M,) episode of each body; t: (B,) elapsed time of each episode at
    the start of the step (not modified); acc: (M, 3) thrust acceleration held over the step;
    tables: (B, K, 12) Sun/Moon node tables; method: RK4 or SEMI_IMPLICIT_EULER.
    """
    B = tables.shape[0]
    M = r.shape[0]
    e0 = np.empty((B, 12))
    interpolate_tables(tables, grid_s, t, e0)
    if method == SEMI_IMPLICIT_EULER:
        # paper Eq. (3): v_{n+1} = v_n + a(r_n, t_n) dt ; r_{n+1} = r_n + v_{n+1} dt
        for m in range(M):
            e = e0[owner[m]]
            ax, ay, az = _accel(r[m, 0], r[m, 1], r[m, 2], fm, e[0], e[1], e[2], e[6], e[7], e[8])
            v[m, 0] += (ax + acc[m, 0]) * dt
            v[m, 1] += (ay + acc[m, 1]) * dt
            v[m, 2] += (az + acc[m, 2]) * dt
            r[m, 0] += v[m, 0] * dt
            r[m, 1] += v[m, 1] * dt
            r[m, 2] += v[m, 2] * dt
        return
    th = np.empty(B)
    t1 = np.empty(B)
    for b in range(B):
        th[b] = t[b] + 0.5 * dt
        t1[b] = t[b] + dt
    eh = np.empty((B, 12))
    e1 = np.empty((B, 12))
    interpolate_tables(tables, grid_s, th, eh)
    interpolate_tables(tables, grid_s, t1, e1)
    h = 0.5 * dt
    for m in range(M):
        o = owner[m]
        x0, y0, z0 = r[m, 0], r[m, 1], r[m, 2]
        u0, w0, q0 = v[m, 0], v[m, 1], v[m, 2]
        tx, ty, tz = acc[m, 0], acc[m, 1], acc[m, 2]
        e = e0[o]
        a1x, a1y, a1z = _accel(x0, y0, z0, fm, e[0], e[1], e[2], e[6], e[7], e[8])
        a1x += tx
        a1y += ty
        a1z += tz
        e = eh[o]
        x2, y2, z2 = x0 + h * u0, y0 + h * w0, z0 + h * q0
        u2, w2, q2 = u0 + h * a1x, w0 + h * a1y, q0 + h * a1z
        a2x, a2y, a2z = _accel(x2, y2, z2, fm, e[0], e[1], e[2], e[6], e[7], e[8])
        a2x += tx
        a2y += ty
        a2z += tz
        x3, y3, z3 = x0 + h * u2, y0 + h * w2, z0 + h * q2
        u3, w3, q3 = u0 + h * a2x, w0 + h * a2y, q0 + h * a2z
        a3x, a3y, a3z = _accel(x3, y3, z3, fm, e[0], e[1], e[2], e[6], e[7], e[8])
        a3x += tx
        a3y += ty
        a3z += tz
        e = e1[o]
        x4, y4, z4 = x0 + dt * u3, y0 + dt * w3, z0 + dt * q3
        u4, w4, q4 = u0 + dt * a3x, w0 + dt * a3y, q0 + dt * a3z
        a4x, a4y, a4z = _accel(x4, y4, z4, fm, e[0], e[1], e[2], e[6], e[7], e[8])
        a4x += tx
        a4y += ty
        a4z += tz
        c = dt / 6.0
        r[m, 0] = x0 + c * (u0 + 2 * u2 + 2 * u3 + u4)
        r[m, 1] = y0 + c * (w0 + 2 * w2 + 2 * w3 + w4)
        r[m, 2] = z0 + c * (q0 + 2 * q2 + 2 * q3 + q4)
        v[m, 0] = u0 + c * (a1x + 2 * a2x + 2 * a3x + a4x)
        v[m, 1] = w0 + c * (a1y + 2 * a2y + 2 * a3y + a4y)
        v[m, 2] = q0 + c * (a1z + 2 * a2z + 2 * a3z + a4z)


# ----------------------------------------------------------------------------- numpy API
def interpolate(table: np.ndarray, grid_s: float, t_s) -> np.ndarray:
    """Sun/Moon states (n, 12) from one (K, 12) node table at elapsed times t_s."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    tables = np.broadcast_to(table, (len(t),) + table.shape)
    out = np.empty((len(t), 12))
    interpolate_tables(np.ascontiguousarray(tables), float(grid_s), t, out)
    return out


def acceleration(r: np.ndarray, ephem: np.ndarray, fm: np.ndarray) -> np.ndarray:
    """Gravitational acceleration for positions r (..., 3) with Sun/Moon states ephem (12,)."""
    r = np.asarray(r, dtype=float)
    flat = np.ascontiguousarray(r.reshape(-1, 3))
    out = np.empty_like(flat)
    accel_bodies(flat, np.zeros(len(flat), np.int64), np.asarray(ephem, float).reshape(1, 12),
                 fm, out)
    return out.reshape(r.shape)


def propagate(
    r0: np.ndarray,
    v0: np.ndarray,
    dt_s: float,
    n_steps: int,
    table: np.ndarray,
    grid_s: float,
    fm: np.ndarray,
    method: str = "rk4",
    t0_s: float = 0.0,
    acc: np.ndarray | None = None,
    keep: bool = False,
):
    """Propagate bodies r0, v0 (..., 3) of one episode n_steps of dt_s (negative: backwards).

    Returns final (r, v), or with keep=True the trajectories of shape (n_steps + 1, ..., 3).
    """
    shape = np.shape(r0)
    r = np.array(r0, dtype=float).reshape(-1, 3)
    v = np.array(v0, dtype=float).reshape(-1, 3)
    owner = np.zeros(len(r), np.int64)
    a = np.zeros_like(r) if acc is None else np.ascontiguousarray(
        np.broadcast_to(np.asarray(acc, float).reshape(-1, 3), r.shape))
    tables = np.ascontiguousarray(table[None])
    code = METHODS[method]
    t = np.array([t0_s], dtype=float)
    if keep:
        rs = np.empty((n_steps + 1,) + r.shape)
        vs = np.empty_like(rs)
        rs[0], vs[0] = r, v
    for i in range(n_steps):
        advance(r, v, owner, t, a, float(dt_s), tables, float(grid_s), fm, code)
        t[0] += dt_s
        if keep:
            rs[i + 1], vs[i + 1] = r, v
    if keep:
        return rs.reshape((n_steps + 1,) + shape), vs.reshape((n_steps + 1,) + shape)
    return r.reshape(shape), v.reshape(shape)


# ----------------------------------------------------------------------------- thrust, fuel
class InvalidActionError(ValueError):
    """An action with NaN/inf entries or the wrong shape."""


def check_actions(action: np.ndarray, batch: int) -> np.ndarray:
    a = np.asarray(action, dtype=float)
    if a.shape != (batch, 3):
        raise InvalidActionError(f"action must have shape ({batch}, 3), got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        rows = np.unique(np.nonzero(bad)[0])[:5].tolist()
        raise InvalidActionError(f"action contains NaN or inf (episodes {rows})")
    return a


def thrust_and_fuel(
    action: np.ndarray,
    mass_kg: np.ndarray,
    fuel_kg: np.ndarray,
    max_thrust_mps2: float,
    interval_s: float,
    isp_s: float,
    basis: np.ndarray | None = None,
):
    """Paper Algorithm 3, batched: a = clip(action, -1, 1) * max_thrust held over interval_s.

    dv = |a| interval, m_used = m (1 - exp(-dv / (Isp g0))). A burn larger than the fuel left
    allows is scaled down to exactly the remaining fuel. The clip applies in the commanded
    frame; with `basis` (B, 3, 3) (rows: that frame's unit vectors in ECI) the acceleration is
    rotated to ECI after it. Returns (acc (B, 3) ECI, dv (B,), fuel_used (B,)).
    """
    a = np.clip(action, -1.0, 1.0) * max_thrust_mps2
    if basis is not None:  # action given in a local frame (rows of `basis`, e.g. RTN)
        a = np.einsum("bij,bi->bj", basis, a)
    dv = norm3(a) * interval_s
    ve = isp_s * C.G0_MPS2
    dry = np.maximum(mass_kg - fuel_kg, 1e-12)
    dv_avail = ve * np.log(mass_kg / dry)
    over = dv > dv_avail
    if over.any():
        scale = np.where(over, dv_avail / np.maximum(dv, 1e-300), 1.0)
        a = a * scale[:, None]
        dv = np.where(over, dv_avail, dv)
    used = mass_kg * (-np.expm1(-dv / ve))
    # a scaled burn uses exactly the fuel left (not m - dry, which leaves ~1e-15 kg residue)
    used = np.where(over, fuel_kg, np.minimum(used, fuel_kg))
    return a, dv, used


# ----------------------------------------------------------------------------- geometry
def norm3(x: np.ndarray) -> np.ndarray:
    """|x| over the last axis: np.linalg.norm(x, axis=-1)'s arithmetic (sqrt of the
    add.reduce of x*x, so the same bits) without its argument handling, for the step loop."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))


@njit(cache=True)
def _rtn_kernel(r, v, out):
    """Per row k: R = r/|r|, N = (r x v)/|r x v|, T = N x R (the order of the numpy
    expressions this replaced, so the bits are the same: tested)."""
    for k in range(r.shape[0]):
        x, y, z = r[k, 0], r[k, 1], r[k, 2]
        a, b, c = v[k, 0], v[k, 1], v[k, 2]
        nr = np.sqrt(x * x + y * y + z * z)
        rx, ry, rz = x / nr, y / nr, z / nr
        n0 = y * c - z * b
        n1 = z * a - x * c
        n2 = x * b - y * a
        nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        hx, hy, hz = n0 / nn, n1 / nn, n2 / nn
        out[k, 0, 0] = rx
        out[k, 0, 1] = ry
        out[k, 0, 2] = rz
        out[k, 1, 0] = hy * rz - hz * ry
        out[k, 1, 1] = hz * rx - hx * rz
        out[k, 1, 2] = hx * ry - hy * rx
        out[k, 2, 0] = hx
        out[k, 2, 1] = hy
        out[k, 2, 2] = hz


def rtn_basis(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows (R, T, N) of the radial / along-track / cross-track frame, shape (..., 3, 3)."""
    r = np.asarray(r, float)
    v = np.asarray(v, float)
    if r.ndim == 2 and r.shape == v.shape:  # the step loop's (B, 3) views: no copies
        out = np.empty((len(r), 3, 3))
        _rtn_kernel(r, v, out)
        return out
    shape = np.broadcast_shapes(r.shape, v.shape)
    rf = np.ascontiguousarray(np.broadcast_to(r, shape)).reshape(-1, 3)
    vf = np.ascontiguousarray(np.broadcast_to(v, shape)).reshape(-1, 3)
    out = np.empty((len(rf), 3, 3))
    _rtn_kernel(rf, vf, out)
    return out.reshape(shape[:-1] + (3, 3))


@njit(cache=True)
def _seg_eval(p0, m0, p1, m1, s):
    """|p(s)|^2, g = p.p' and g' on the cubic Hermite p(s) (s in step fractions)."""
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = s3 - 2.0 * s2 + s
    h01 = -2.0 * s3 + 3.0 * s2
    h11 = s3 - s2
    d00 = 6.0 * s2 - 6.0 * s
    d10 = 3.0 * s2 - 4.0 * s + 1.0
    d11 = 3.0 * s2 - 2.0 * s
    e00 = 12.0 * s - 6.0
    e10 = 6.0 * s - 4.0
    e11 = 6.0 * s - 2.0
    q = 0.0
    g = 0.0
    gp = 0.0
    for i in range(3):
        p = h00 * p0[i] + h10 * m0[i] + h01 * p1[i] + h11 * m1[i]
        dp = d00 * p0[i] + d10 * m0[i] - d00 * p1[i] + d11 * m1[i]
        ddp = e00 * p0[i] + e10 * m0[i] - e00 * p1[i] + e11 * m1[i]
        q += p * p
        g += p * dp
        gp += dp * dp + p * ddp
    return q, g, gp


SEGMENT_GRID = 16  # sub-intervals scanned for sign changes of p.p' (at most 5 roots)


@njit(cache=True)
def _pair_min(a0, w0, a1, w1, dt, iters, m0, m1):
    """(min |p|^2, s at the min) of one pair over one step (m0, m1: scratch (3,))."""
    for i in range(3):
        m0[i] = w0[i] * dt
        m1[i] = w1[i] * dt
    best, g_prev, _ = _seg_eval(a0, m0, a1, m1, 0.0)
    sb = 0.0
    q1, _, _ = _seg_eval(a0, m0, a1, m1, 1.0)
    if q1 < best:
        best = q1
        sb = 1.0
    s_prev = 0.0
    for k in range(1, SEGMENT_GRID + 1):
        s_k = k / SEGMENT_GRID
        _, g_k, _ = _seg_eval(a0, m0, a1, m1, s_k)
        if g_prev < 0.0 <= g_k:  # a local minimum of |p| lies in [s_prev, s_k]
            lo = s_prev
            hi = s_k
            x = 0.5 * (lo + hi)
            for _ in range(iters):  # Newton on p.p' = 0, safeguarded by bisection
                _, gx, gpx = _seg_eval(a0, m0, a1, m1, x)
                if gx > 0.0:
                    hi = x
                else:
                    lo = x
                xn = x - gx / gpx if gpx > 0.0 else 0.5 * (lo + hi)
                if not (lo <= xn <= hi):
                    xn = 0.5 * (lo + hi)
                if xn == x:
                    break
                x = xn
            qx, _, _ = _seg_eval(a0, m0, a1, m1, x)
            if qx < best:
                best = qx
                sb = x
        s_prev = s_k
        g_prev = g_k
    return best, sb


@njit(cache=True)
def _segment_min_kernel(p0, w0, p1, w1, dt, iters, d_out, s_out):
    m0 = np.empty(3)
    m1 = np.empty(3)
    for n in range(p0.shape[0]):
        best, sb = _pair_min(p0[n], w0[n], p1[n], w1[n], dt, iters, m0, m1)
        d_out[n] = np.sqrt(best)
        s_out[n] = sb


@njit(cache=True)
def _norm_vec3(x):
    return np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])

# Hermite basis bounds on [0, 1]: |h10|, |h11| <= 4/27 and 0 <= h01 <= 1, so with
# p(s) = p0 + h01 (p1 - p0) + h10 m0 + h11 m1 (and the same from p1's side),
# |p(s)| >= max(|p0|, |p1|) - |p1 - p0| - 4/27 (|m0| + |m1|).
_H_MAX = 4.0 / 27.0


@njit(cache=True)
def _episode_min_kernel(p0, w0, p1, w1, mask, dt, iters, out):
    """out[b] = min(out[b], min over unmasked n of the pair minimum): the same value as the
    per-pair kernel's minimum, computing only the pairs that can attain it."""
    m0 = np.empty(3)
    m1 = np.empty(3)
    dp = np.empty(3)
    B, N = mask.shape
    far_end = np.empty(N)  # max(|p0|, |p1|) per pair
    for b in range(B):
        # an upper bound on the minimum: the nearest endpoint (and what earlier substeps had)
        upper = out[b]
        for n in range(N):
            if mask[b, n]:
                d0 = _norm_vec3(p0[b, n])
                d1 = _norm_vec3(p1[b, n])
                upper = min(upper, d0, d1)
                far_end[n] = max(d0, d1)
        best = out[b]
        for n in range(N):
            if not mask[b, n]:
                continue
            for i in range(3):
                dp[i] = p1[b, n, i] - p0[b, n, i]
            lower = (far_end[n] - _norm_vec3(dp)
                     - _H_MAX * dt * (_norm_vec3(w0[b, n]) + _norm_vec3(w1[b, n])))
            if lower > upper * (1.0 + 1e-9) + 1e-6:  # cannot be the minimum (with margin)
                continue
            q, _ = _pair_min(p0[b, n], w0[b, n], p1[b, n], w1[b, n], dt, iters, m0, m1)
            d = np.sqrt(q)
            if d < best:
                best = d
        out[b] = best


def episode_min_distance(p0, w0, p1, w1, mask, dt_s: float, out, newton_iters: int = 8):
    """Per episode, the closest approach over one step to any unmasked object, folded into
    `out` (B,) in place: out = min(out, min_n segment_min_distance(...)[b, n]), exactly
    (pairs whose distance bound shows they cannot attain it are skipped)."""
    _episode_min_kernel(np.ascontiguousarray(p0, dtype=float),
                        np.ascontiguousarray(w0, dtype=float),
                        np.ascontiguousarray(p1, dtype=float),
                        np.ascontiguousarray(w1, dtype=float),
                        np.ascontiguousarray(mask, dtype=np.bool_), float(dt_s),
                        int(newton_iters), out)
    return out


def segment_min_distance(p0, w0, p1, w1, dt_s: float, newton_iters: int = 8):
    """Closest approach of a relative motion inside one step, from both ends' states.

    p0, w0 / p1, w1: relative position and velocity (..., 3) at the start / end of a step of
    length dt_s. The path is the cubic Hermite through both ends, p(s) = h00 p0 + h10 dt w0 +
    h01 p1 + h11 dt w1. |p|^2 is a degree-6 polynomial with up to three interior minima
    (a thrusting agent at low relative speed bends the path), so every sign change of p.p'
    from - to + on a 16-interval grid is refined by safeguarded Newton (at most newton_iters
    steps) and the smallest of those minima and both ends is returned. Returns
    (d_min, s_min), s_min in [0, 1] the fraction of the step at which it occurs.
    """
    arrs = [np.ascontiguousarray(np.asarray(x, float)) for x in (p0, w0, p1, w1)]
    shape = np.broadcast_shapes(*(a.shape for a in arrs))
    flat = [np.ascontiguousarray(np.broadcast_to(a, shape)).reshape(-1, 3) for a in arrs]
    d = np.empty(len(flat[0]))
    s = np.empty(len(flat[0]))
    _segment_min_kernel(flat[0], flat[1], flat[2], flat[3], float(dt_s), int(newton_iters), d, s)
    return d.reshape(shape[:-1]), s.reshape(shape[:-1])
