"""2-D probability of collision of short-term encounters (batched, SI units).

Model (Foster 1992, Chan 2008, Alfano 2005): over a short encounter the relative motion is a
straight line and the combined position covariance is constant, so the collision
probability is the integral of the relative-position Gaussian, projected on the conjunction
plane (normal v_rel), over the disc of radius HBR (the combined hard-body radius) centred on
the primary:

    Pc = integral_{|p| <= R} N(p; m, C2) dp,   m = (d, 0), C2 = P C P^T, P = rows (x, y)

(`frame.encounter_frame`). In the principal axes of C2 (major w: sigma_w, minor u: sigma_u)
with the miss components (mu_w, mu_u), the inner integral along the major axis is an
erf-difference, leaving the one-dimensional integral

    Pc = int_{-R}^{R} phi((u - mu_u) / sigma_u) / sigma_u * E(sqrt(R^2 - u^2)) du,
    E(c) = Phi((c - mu_w) / sigma_w) - Phi((-c - mu_w) / sigma_w).

`pc_foster` evaluates it with u = R sin(theta) (removes the square-root end-point
singularity) by adaptive Gauss-Kronrod (7, 15) quadrature (QUADPACK's error estimate, global
bisection of the worst panel until the summed estimate is below rtol * |Pc|), with break
points at the Gaussian's centre and +-1, 3, 6, 10 sigma_u, at the e-folding lengths of its
tail when the centre lies outside the disc, and where the chord half-length crosses mu_w
(+-3 sigma_w). Every erf
difference is formed without cancellation (erfc of positive arguments, or Gauss-Legendre on
exp(-t^2) for short intervals), so tiny probabilities keep their relative accuracy down to
underflow (Pc < ~1e-300 returns 0, never NaN). Default target: 1e-11 relative.

`pc_polar` is an independent cross-check: a direct 2-D quadrature of the density over the
disc in polar coordinates about the disc centre (Gauss-Legendre in radius, trapezoid in angle,
spectrally accurate for this periodic integrand), no erf, no principal-axis reduction of the
integration domain.

`pc_square` is the closed-form probability of a square of side 2 HBR or of the equal-area
square (side sqrt(pi) HBR) aligned with the principal axes (Pc2D_Foster's 'square' and
'squareEquArea' options): a product of two erf-differences. It approximates the disc: for
HBR << sigma the equal-area square differs from the disc by O((HBR / sigma)^2) relative.

`pc_max` maximises Pc over a scale factor k of the combined covariance (C -> k C), for
covariances that are unknown or not trusted (Alfano 2005; for an isotropic sigma and
HBR << d the maximum is at sigma = d / sqrt(2) with Pc_max ~ HBR^2 / (e d^2)).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from satavoid.risk.covariance import PSD_RTOL, SYMMETRY_RTOL, CovarianceError, _psd3
from satavoid.risk.frame import DegenerateEncounterError, RiskInputError, _frame_row, as_vectors

# Gauss-Kronrod (7, 15) rule on [-1, 1]: Kronrod nodes (positive half, descending, the odd
# entries are the 7-point Gauss nodes) and weights; exact for polynomials of degree 22 (K15)
# and 13 (G7) (tested).
_XGK = np.array(
    [
        0.991455371120812639206854697526329,
        0.949107912342758524526189684047851,
        0.864864423359769072789712788640926,
        0.741531185599394439863864773280788,
        0.586087235467691130294144845693013,
        0.405845151377397166906606412076961,
        0.207784955007898467600689403773245,
        0.0,
    ]
)
_WGK = np.array(
    [
        0.022935322010529224963732008058970,
        0.063092092629978553290700663189204,
        0.104790010322250183839876322541518,
        0.140653259715525918745189590510238,
        0.169004726639267902826583426598550,
        0.190350578064785409913256402421014,
        0.204432940075298892414161999234649,
        0.209482141084727828012999174891714,
    ]
)
_WG = np.array(
    [
        0.129484966168869693270611432679082,
        0.279705391489276667901467771423780,
        0.381830050505118944950369775488975,
        0.417959183673469387755102040816327,
    ]
)
_XGL8, _WGL8 = np.polynomial.legendre.leggauss(8)

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_HALF_PI = 0.5 * math.pi
MAX_PANELS = 512
DEFAULT_RTOL = 1e-11
# In-plane covariance counted singular below this eigenvalue ratio (sigma ratio 1e6); the
# small eigenvalue of a float64 covariance is only known to ~1e-16 of the large one, so Pc
# loses relative accuracy ~1e-16 * l1 / l2 as the ratio approaches this limit.
PLANE_RTOL = 1e-12
CONTAINED_SIGMAS = 40.0  # disc contains the 40-sigma ellipse: Pc = 1 (complement < 1e-300)

OK = 0
ZERO_VELOCITY = 1
NOT_PSD = 2
SINGULAR_PLANE = 3
ASYMMETRIC = 4
NOT_CONVERGED = 5


# ----------------------------------------------------------------------------- kernels
@njit(cache=True)
def _erf_diff(t_lo, t_hi):
    """erf(t_hi) - erf(t_lo) for t_lo <= t_hi without cancellation."""
    if t_lo >= 0.0:  # both tails on the right: erfc difference
        p, q = t_lo, t_hi
    elif t_hi <= 0.0:  # mirror onto the right
        p, q = -t_hi, -t_lo
    else:  # straddles 0: a sum of two positive terms
        return math.erf(t_hi) - math.erf(t_lo)
    delta = q - p
    mid = 0.5 * (p + q)
    if delta * max(1.0, mid) < 0.2:  # short interval: Gauss-Legendre on (2/sqrt(pi)) e^{-t^2}
        h = 0.5 * delta
        s = 0.0
        for i in range(8):
            t = mid + h * _XGL8[i]
            s += _WGL8[i] * math.exp(-t * t)
        return 2.0 * _INV_SQRT_PI * h * s
    return math.erfc(p) - math.erfc(q)


@njit(cache=True)
def _integrand(theta, R, mu_u, su, mu_w, sw):
    u = R * math.sin(theta)
    c = R * math.cos(theta)
    if c <= 0.0:
        return 0.0
    z = (u - mu_u) / su
    g = math.exp(-0.5 * z * z) * (_INV_SQRT_2PI / su)
    if g == 0.0:
        return 0.0
    k = 1.0 / (_SQRT2 * sw)
    e = 0.5 * _erf_diff((-c - mu_w) * k, (c - mu_w) * k)
    return g * e * c


@njit(cache=True)
def _gk15(a, b, R, mu_u, su, mu_w, sw):
    """(Kronrod 15-point value, error estimate) on [a, b]: QUADPACK's qk15 estimate
    resasc * min(1, (200 |K15 - G7| / resasc)^1.5), resasc ~ int |f - mean f|."""
    c = 0.5 * (a + b)
    h = 0.5 * (b - a)
    fv = np.empty(15)
    fv[7] = _integrand(c, R, mu_u, su, mu_w, sw)
    for j in range(7):
        dx = h * _XGK[j]
        fv[j] = _integrand(c - dx, R, mu_u, su, mu_w, sw)
        fv[14 - j] = _integrand(c + dx, R, mu_u, su, mu_w, sw)
    rk = fv[7] * _WGK[7]
    rg = fv[7] * _WG[3]
    for j in range(7):
        rk += _WGK[j] * (fv[j] + fv[14 - j])
        if j % 2 == 1:
            rg += _WG[j // 2] * (fv[j] + fv[14 - j])
    mean = 0.5 * rk
    asc = _WGK[7] * abs(fv[7] - mean)
    for j in range(7):
        asc += _WGK[j] * (abs(fv[j] - mean) + abs(fv[14 - j] - mean))
    err = abs((rk - rg) * h)
    asc *= abs(h)
    if asc != 0.0 and err != 0.0:
        err = asc * min(1.0, (200.0 * err / asc) ** 1.5)
    return rk * h, err


@njit(cache=True)
def _add_break(bp, n, u, R):
    if -R < u < R:
        bp[n] = math.asin(u / R)
        return n + 1
    return n


@njit(cache=True)
def _disc_integral(R, mu_u, su, mu_w, sw, rtol):
    """(Pc, converged) of the principal-axis problem, mu_u, mu_w >= 0."""
    if not R > 0.0:
        return 0.0, True
    dist = math.sqrt(mu_u * mu_u + mu_w * mu_w)
    if R - dist > CONTAINED_SIGMAS * max(su, sw):
        return 1.0, True
    bp = np.empty(32)
    n = 0
    for k in (0.0, -1.0, 1.0, -3.0, 3.0, -6.0, 6.0, -10.0, 10.0):
        n = _add_break(bp, n, mu_u + k * su, R)
    if mu_u > R:  # Gaussian centre beyond the disc: its tail's e-folding lengths from the edge
        ell = su * su / (mu_u - R)
        for k in (0.5, 2.0, 8.0, 32.0):
            n = _add_break(bp, n, R - k * ell, R)
    if mu_w < R:  # chord half-length c(u) crossing mu_w (+- 3 sigma_w)
        for k in (-3.0, 0.0, 3.0):
            cc = mu_w + k * sw
            if 0.0 < cc < R:
                uu = math.sqrt(R * R - cc * cc)
                n = _add_break(bp, n, uu, R)
                n = _add_break(bp, n, -uu, R)
    bp[n] = -_HALF_PI
    bp[n + 1] = _HALF_PI
    n += 2
    pts = np.sort(bp[:n])
    a = np.empty(MAX_PANELS)
    b = np.empty(MAX_PANELS)
    val = np.empty(MAX_PANELS)
    err = np.empty(MAX_PANELS)
    m = 0
    for i in range(n - 1):
        if pts[i + 1] > pts[i]:
            a[m] = pts[i]
            b[m] = pts[i + 1]
            val[m], err[m] = _gk15(a[m], b[m], R, mu_u, su, mu_w, sw)
            m += 1
    while True:
        total = 0.0
        etot = 0.0
        worst = 0
        for i in range(m):
            total += val[i]
            etot += err[i]
            if err[i] > err[worst]:
                worst = i
        if etot <= max(rtol * abs(total), 1e-300):
            return total, True
        if m + 1 > MAX_PANELS:
            return total, False
        lo = a[worst]
        hi = b[worst]
        mid = 0.5 * (lo + hi)
        if not (lo < mid < hi):  # cannot split further
            return total, False
        b[worst] = mid
        val[worst], err[worst] = _gk15(lo, mid, R, mu_u, su, mu_w, sw)
        a[m] = mid
        b[m] = hi
        val[m], err[m] = _gk15(mid, hi, R, mu_u, su, mu_w, sw)
        m += 1


@njit(cache=True)
def _plane_problem(r, v, C, basis, out, miss_norm):
    """Project onto the conjunction plane and reduce to principal axes.

    out = (mu_u, sigma_u, mu_w, sigma_w) with mu_u, mu_w >= 0 (disc symmetry); returns a
    status code."""
    if not _frame_row(r, v, basis):
        return ZERO_VELOCITY
    scale = 0.0
    for i in range(3):
        for j in range(3):
            scale = max(scale, abs(C[i, j]))
    for i in range(3):
        for j in range(i + 1, 3):
            if abs(C[i, j] - C[j, i]) > SYMMETRY_RTOL * max(scale, 1e-300):
                return ASYMMETRIC
    a00 = C[0, 0]
    a11 = C[1, 1]
    a22 = C[2, 2]
    a01 = 0.5 * (C[0, 1] + C[1, 0])
    a02 = 0.5 * (C[0, 2] + C[2, 0])
    a12 = 0.5 * (C[1, 2] + C[2, 1])
    top = max(a00, a11, a22)  # >= largest eigenvalue / 3 for a PSD matrix
    if not top > 0.0 or not _psd3(a00, a11, a22, a01, a02, a12, PSD_RTOL * top):
        return NOT_PSD
    # 2x2 projected covariance P C P^T, P = rows x, y of the basis
    s = np.empty((2, 3))
    for p in range(2):
        for j in range(3):
            s[p, j] = (
                (a00 if j == 0 else a01 if j == 1 else a02) * basis[p, 0]
                + (a01 if j == 0 else a11 if j == 1 else a12) * basis[p, 1]
                + (a02 if j == 0 else a12 if j == 1 else a22) * basis[p, 2]
            )
    cxx = s[0, 0] * basis[0, 0] + s[0, 1] * basis[0, 1] + s[0, 2] * basis[0, 2]
    cxy = s[0, 0] * basis[1, 0] + s[0, 1] * basis[1, 1] + s[0, 2] * basis[1, 2]
    cyy = s[1, 0] * basis[1, 0] + s[1, 1] * basis[1, 1] + s[1, 2] * basis[1, 2]
    half = 0.5 * (cxx - cyy)
    rad = math.sqrt(half * half + cxy * cxy)
    l1 = 0.5 * (cxx + cyy) + rad
    if not l1 > 0.0:
        return SINGULAR_PLANE
    l2 = (cxx * cyy - cxy * cxy) / l1  # the small eigenvalue without cancellation
    if not l2 > PLANE_RTOL * l1:
        return SINGULAR_PLANE
    phi = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)  # major axis angle from x in the plane
    d = r[0] * basis[0, 0] + r[1] * basis[0, 1] + r[2] * basis[0, 2]  # miss = (d, 0)
    if miss_norm:  # |r_rel| placed along x (inputs taken as exactly at TCA)
        d = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    out[0] = abs(d * math.sin(phi))  # along the minor axis (-sin phi, cos phi)
    out[1] = math.sqrt(l2)
    out[2] = abs(d * math.cos(phi))  # along the major axis (cos phi, sin phi)
    out[3] = math.sqrt(l1)
    return OK


@njit(cache=True)
def foster_point(r, v, C, hbr, rtol, miss_norm, basis, prob):
    """(Pc, status) of one encounter (r, v (3,), C (3, 3) position covariance, hbr, the
    checks of `pc_foster` on C and v, not on finiteness); basis (3, 3) and prob (4,) are
    scratch. The kernel of `pc_foster`, callable from other numba kernels (the ray exits
    of `satavoid.operational.burns`)."""
    st = _plane_problem(r, v, C, basis, prob, miss_norm)
    if st != OK:
        return np.nan, st
    val, conv = _disc_integral(hbr, prob[0], prob[1], prob[2], prob[3], rtol)
    return min(max(val, 0.0), 1.0), (OK if conv else NOT_CONVERGED)


@njit(cache=True)
def _foster_kernel(r, v, C, hbr, rtol, miss_norm, pc, status):
    basis = np.empty((3, 3))
    prob = np.empty(4)
    for k in range(r.shape[0]):
        pc[k], status[k] = foster_point(r[k], v[k], C[k], hbr[k], rtol, miss_norm, basis, prob)


@njit(cache=True)
def _square_kernel(r, v, C, half_side, miss_norm, pc, status):
    basis = np.empty((3, 3))
    prob = np.empty(4)
    for k in range(r.shape[0]):
        st = _plane_problem(r[k], v[k], C[k], basis, prob, miss_norm)
        status[k] = st
        if st != OK:
            pc[k] = np.nan
            continue
        a = half_side[k]
        ku = 1.0 / (_SQRT2 * prob[1])
        kw = 1.0 / (_SQRT2 * prob[3])
        pu = 0.5 * _erf_diff((prob[0] - a) * ku, (prob[0] + a) * ku)
        pw = 0.5 * _erf_diff((prob[2] - a) * kw, (prob[2] + a) * kw)
        pc[k] = pu * pw


@njit(cache=True)
def _principal_kernel(r, v, C, miss_norm, out, status):
    basis = np.empty((3, 3))
    for k in range(r.shape[0]):
        status[k] = _plane_problem(r[k], v[k], C[k], basis, out[k], miss_norm)


# ----------------------------------------------------------------------------- inputs
class _Batch(NamedTuple):
    r: np.ndarray
    v: np.ndarray
    cov: np.ndarray
    hbr: np.ndarray
    single: bool


def _prepare(r_rel_m, v_rel_mps, cov_rel_m2, hbr_m) -> _Batch:
    single = (
        np.ndim(r_rel_m) == 1
        and np.ndim(v_rel_mps) == 1
        and np.ndim(cov_rel_m2) == 2
        and np.ndim(hbr_m) == 0
    )
    r = as_vectors(r_rel_m, "r_rel_m")
    v = as_vectors(v_rel_mps, "v_rel_mps")
    c = np.asarray(cov_rel_m2, dtype=float)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1] != c.shape[2] or c.shape[1] not in (3, 6):
        raise RiskInputError(
            f"cov_rel_m2 must have shape (B, 3, 3) or (B, 6, 6) (position "
            f"block used), got {np.shape(cov_rel_m2)}"
        )
    c = c[:, :3, :3]
    bad = ~np.isfinite(c).all(axis=(1, 2))
    if bad.any():
        raise CovarianceError(
            "combined covariance cov_rel_m2 contains NaN or inf at batch "
            f"rows {np.flatnonzero(bad)[:5].tolist()}"
        )
    h = np.atleast_1d(np.asarray(hbr_m, dtype=float))
    if h.ndim != 1:
        raise RiskInputError(f"hbr_m must be a scalar or shape (B,), got {np.shape(hbr_m)}")
    if np.isnan(h).any() or (h < 0).any():
        raise RiskInputError(
            f"hbr_m must be >= 0 (inf allowed), got NaN or negative at "
            f"rows {np.flatnonzero(np.isnan(h) | (h < 0))[:5].tolist()}"
        )
    try:
        n = np.broadcast_shapes(r.shape[:1], v.shape[:1], c.shape[:1], h.shape)[0]
    except ValueError as exc:
        raise RiskInputError(
            f"batch sizes differ: r_rel_m {r.shape}, v_rel_mps {v.shape}, cov_rel_m2 "
            f"{c.shape}, hbr_m {h.shape}"
        ) from exc
    return _Batch(
        np.ascontiguousarray(np.broadcast_to(r, (n, 3))),
        np.ascontiguousarray(np.broadcast_to(v, (n, 3))),
        np.ascontiguousarray(np.broadcast_to(c, (n, 3, 3))),
        np.ascontiguousarray(np.broadcast_to(h, (n,))),
        single,
    )


MISS_CONVENTIONS = ("projected", "norm")


def _miss_flag(miss: str) -> bool:
    if miss not in MISS_CONVENTIONS:
        raise RiskInputError(f"miss must be one of {MISS_CONVENTIONS}, got {miss!r}")
    return miss == "norm"


def raise_status(status: np.ndarray, what: str = "2-D Pc") -> None:
    if (status == OK).all():
        return
    rows = lambda code: np.flatnonzero(status == code)[:5].tolist()  # noqa: E731
    if (status == ZERO_VELOCITY).any():
        raise DegenerateEncounterError(
            f"{what}: zero relative velocity at batch rows {rows(ZERO_VELOCITY)}; the 2-D "
            "short-term encounter model is undefined there, use pc_3d"
        )
    if (status == ASYMMETRIC).any():
        raise CovarianceError(
            f"{what}: combined covariance cov_rel_m2 is not symmetric at "
            f"batch rows {rows(ASYMMETRIC)}"
        )
    if (status == NOT_PSD).any():
        raise CovarianceError(
            f"{what}: combined covariance cov_rel_m2 is not positive "
            f"semi-definite (or is zero) at batch rows {rows(NOT_PSD)}"
        )
    if (status == SINGULAR_PLANE).any():
        raise CovarianceError(
            f"{what}: combined covariance cov_rel_m2 projected on the "
            f"conjunction plane is singular at batch rows "
            f"{rows(SINGULAR_PLANE)}"
        )
    if (status == NOT_CONVERGED).any():
        raise RuntimeError(
            f"{what}: quadrature did not converge at batch rows "
            f"{rows(NOT_CONVERGED)} (report the inputs: this is a defect)"
        )


# ----------------------------------------------------------------------------- public API
def pc_foster(
    r_rel_m, v_rel_mps, cov_rel_m2, hbr_m, rtol: float = DEFAULT_RTOL, miss: str = "projected"
):
    """2-D Pc of short-term encounters (Foster's integral over the hard-body disc).

    r_rel_m, v_rel_mps: secondary minus primary, (B, 3) or (3,), inertial, at (or near) TCA.
    cov_rel_m2: combined position covariance C1 + C2 in the same frame, (B, 3, 3) or (3, 3)
    (a 6x6 is accepted, its position block is used). hbr_m: combined hard-body radius, scalar
    or (B,), >= 0 (inf gives 1). Returns Pc (B,) (a float for single inputs).

    miss: "projected" (default) takes the miss distance as |r_perp|, the closest approach of
    straight-line relative motion, so r_rel may be given near TCA; "norm" takes |r_rel|
    (placed along the in-plane miss direction), the convention of NASA CARA's PcCircle /
    Pc2D_Foster, identical when r_rel is exactly perpendicular to v_rel.

    Raises DegenerateEncounterError for zero relative velocity (use pc_3d), CovarianceError
    for a non-symmetric, non-PSD or in-plane singular combined covariance, RiskInputError
    for NaN/inf inputs or a negative HBR, RuntimeError if the quadrature fails to converge.
    """
    b = _prepare(r_rel_m, v_rel_mps, cov_rel_m2, hbr_m)
    pc = np.empty(len(b.r))
    status = np.empty(len(b.r), dtype=np.int64)
    _foster_kernel(b.r, b.v, b.cov, b.hbr, float(rtol), _miss_flag(miss), pc, status)
    raise_status(status, "pc_foster")
    return float(pc[0]) if b.single else pc


def pc_square(
    r_rel_m, v_rel_mps, cov_rel_m2, hbr_m, equal_area: bool = True, miss: str = "projected"
):
    """Closed-form Pc of a square aligned with the principal axes of the projected
    covariance: side sqrt(pi) HBR (equal area with the disc, default) or 2 HBR (the
    circumscribed square, an upper bound). Same inputs and errors as `pc_foster`."""
    b = _prepare(r_rel_m, v_rel_mps, cov_rel_m2, hbr_m)
    half = b.hbr * (0.5 * math.sqrt(math.pi) if equal_area else 1.0)
    pc = np.empty(len(b.r))
    status = np.empty(len(b.r), dtype=np.int64)
    _square_kernel(b.r, b.v, b.cov, np.ascontiguousarray(half), _miss_flag(miss), pc, status)
    raise_status(status, "pc_square")
    return float(pc[0]) if b.single else pc


def encounter_plane(r_rel_m, v_rel_mps, cov_rel_m2, miss: str = "projected"):
    """(miss_minor, sigma_minor, miss_major, sigma_major) (B, 4) of each encounter: the miss
    vector's absolute components along the principal axes of the projected covariance and
    the standard deviations along them (m). Same errors as `pc_foster`."""
    b = _prepare(r_rel_m, v_rel_mps, cov_rel_m2, 0.0)
    out = np.empty((len(b.r), 4))
    status = np.empty(len(b.r), dtype=np.int64)
    _principal_kernel(b.r, b.v, b.cov, _miss_flag(miss), out, status)
    raise_status(status, "encounter_plane")
    return out[0] if b.single else out


def pc_polar(
    r_rel_m,
    v_rel_mps,
    cov_rel_m2,
    hbr_m,
    n_radial: int = 64,
    n_angular: int = 128,
    miss: str = "projected",
):
    """Cross-check of `pc_foster` by direct 2-D quadrature of the projected density over the
    disc in polar coordinates about the disc centre: Gauss-Legendre in radius (n_radial
    nodes), trapezoid rule in angle (n_angular, exponentially convergent for the periodic
    integrand). Accurate when HBR is not much larger than the minor sigma (resolution
    HBR / n_radial); vectorised numpy, O(B n_radial n_angular) memory."""
    b = _prepare(r_rel_m, v_rel_mps, cov_rel_m2, hbr_m)
    P = encounter_plane(b.r, b.v, b.cov, miss)
    mu_u, su, mu_w, sw = P[:, 0], P[:, 1], P[:, 2], P[:, 3]
    x, w = np.polynomial.legendre.leggauss(n_radial)
    rho = 0.5 * (x + 1.0)[None, :, None] * b.hbr[:, None, None]  # (B, nr, 1)
    wr = 0.5 * w[None, :, None] * b.hbr[:, None, None]
    ang = (2.0 * np.pi / n_angular) * np.arange(n_angular)[None, None, :]
    # density centred on the miss point; disc centred on the origin (primary)
    uu = rho * np.sin(ang) - mu_u[:, None, None]
    ww = rho * np.cos(ang) - mu_w[:, None, None]
    dens = np.exp(-0.5 * ((uu / su[:, None, None]) ** 2 + (ww / sw[:, None, None]) ** 2))
    dens /= (2.0 * np.pi * su * sw)[:, None, None]
    pc = (dens * rho * wr).sum(axis=(1, 2)) * (2.0 * np.pi / n_angular)
    return float(pc[0]) if b.single else pc


class PcMax(NamedTuple):
    pc: np.ndarray  # maximum Pc over the covariance scale factor
    scale: np.ndarray  # the factor k (C -> k C) that attains it (0: the disc covers the miss)


def pc_isotropic(miss_m, sigma_m, hbr_m):
    """Pc for an isotropic in-plane sigma (Rician integral, exact up to the quadrature):
    used as the reference for pc_max's closed form. Vectorised."""
    d = np.asarray(miss_m, float)
    s = np.asarray(sigma_m, float)
    R = np.asarray(hbr_m, float)
    d, s, R = np.broadcast_arrays(d, s, R)
    flat = [np.ascontiguousarray(x.reshape(-1)) for x in (d, s, R)]
    n = len(flat[0])
    r = np.zeros((n, 3))
    r[:, 0] = flat[0]
    v = np.zeros((n, 3))
    v[:, 2] = 1.0
    cov = np.zeros((n, 3, 3))
    cov[:, 0, 0] = cov[:, 1, 1] = cov[:, 2, 2] = flat[1] ** 2
    return pc_foster(r, v, cov, flat[2]).reshape(d.shape)


def pc_max(
    r_rel_m,
    v_rel_mps,
    cov_rel_m2,
    hbr_m,
    decades: float = 8.0,
    grid_per_decade: int = 8,
    rtol: float = 1e-9,
) -> PcMax:
    """Maximum of pc_foster over a scale factor k > 0 of the combined covariance (C -> k C).

    A bounded one-dimensional maximisation in log k: a grid of `grid_per_decade` points per
    decade over k0 * 10**[-decades, decades] (k0 = d^2 / (2 sqrt(l1 l2)), the isotropic
    optimum), then golden-section refinement around the best grid point. When the disc
    contains the miss point (d < HBR) Pc -> 1 as k -> 0: returns pc 1 and scale 0.
    Returns PcMax(pc, scale) arrays (B,) (floats for single inputs)."""
    b = _prepare(r_rel_m, v_rel_mps, cov_rel_m2, hbr_m)
    P = encounter_plane(b.r, b.v, b.cov)
    d = np.hypot(P[:, 0], P[:, 2])
    k0 = d * d / (2.0 * P[:, 1] * P[:, 3])
    inside = d < b.hbr
    k0 = np.where(inside | (k0 <= 0), 1.0, k0)

    def f(logk):
        return pc_foster(b.r, b.v, b.cov * np.exp(logk)[:, None, None], b.hbr)

    grid = np.linspace(-decades, decades, int(2 * decades * grid_per_decade) + 1) * np.log(10.0)
    base = np.log(k0)
    vals = np.stack([f(base + g) for g in grid], axis=1)  # (B, G)
    ib = np.argmax(vals, axis=1)
    step = grid[1] - grid[0]
    lo = base + grid[np.maximum(ib - 1, 0)]
    hi = base + grid[np.minimum(ib + 1, len(grid) - 1)]
    gr = (math.sqrt(5.0) - 1.0) / 2.0
    x1 = hi - gr * (hi - lo)
    x2 = lo + gr * (hi - lo)
    f1, f2 = f(x1), f(x2)
    n_iter = int(math.ceil(math.log(rtol / (2 * step)) / math.log(gr))) + 1
    for _ in range(max(n_iter, 1)):
        left = f1 >= f2  # the maximum lies in [lo, x2], else in [x1, hi]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        xn = np.where(left, hi - gr * (hi - lo), lo + gr * (hi - lo))
        fn = f(xn)
        x1, f1, x2, f2 = (
            np.where(left, xn, x2),
            np.where(left, fn, f2),
            np.where(left, x1, xn),
            np.where(left, f1, fn),
        )
    xb = np.where(f1 >= f2, x1, x2)
    best = np.maximum(np.maximum(f1, f2), vals.max(axis=1))
    scale = np.where(np.maximum(f1, f2) >= vals.max(axis=1), np.exp(xb), np.exp(base + grid[ib]))
    best = np.where(inside, 1.0, best)
    scale = np.where(inside, 0.0, scale)
    if b.single:
        return PcMax(float(best[0]), float(scale[0]))
    return PcMax(best, scale)
