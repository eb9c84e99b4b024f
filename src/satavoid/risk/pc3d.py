"""Pc of slow / long encounters where the 2-D short-term model fails: seeded Monte Carlo.

Method (Alfano 2009, "Satellite Conjunction Monte Carlo Analysis", AAS 09-233): draw both
objects' 6-D states at their common epoch from their Gaussian covariances, propagate every
pair over a time window, and count a hit when the pair's separation falls to the combined
hard-body radius or below at ANY instant of the window. Between the propagation nodes the
relative motion is the cubic Hermite through both ends' relative positions and velocities
(`satavoid.astro.dynamics.segment_min_distance`, the project's closest-approach kernel),
whose interpolation error at the default node spacing (1/400 of the shorter orbital period)
is far below a millimetre for Earth orbits. No assumption of straight-line motion, constant
covariance or a single pass is made, so it applies to GEO co-located objects with mm/s to
cm/s relative speeds and to encounters with several close approaches in the window.

Propagation: any callable propagator(r_m, v_mps, dt_s) -> (r_m, v_mps) that advances
arrays (n, 3) of inertial states by dt_s (negative allowed) with the same dynamics for every
row. The default, `kepler_propagator()`, is exact two-body Keplerian motion (universal
variables, numba): the dynamics of Alfano's 2009 test cases, and equal to the project's
integrator `satavoid.astro.dynamics.propagate` with J2, Sun and Moon switched off (tested).
`astro_propagator` wraps that integrator so the project's full force model can be used.

The estimate is hits / trials with a two-sided confidence interval (Wilson score by
default, or Clopper-Pearson exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from satavoid.astro import constants as AC
from satavoid.astro.dynamics import segment_min_distance
from satavoid.risk.covariance import check_covariance
from satavoid.risk.frame import RiskInputError

NODES_PER_PERIOD = 400
_H_MAX = 4.0 / 27.0  # bound of the Hermite basis functions h10, h11 on [0, 1]


# ----------------------------------------------------------------------------- Kepler
@njit(cache=True)
def _stumpff(z):
    """Stumpff functions c2(z), c3(z) (series near z = 0)."""
    if abs(z) < 0.1:
        c2 = 0.0
        c3 = 0.0
        t2 = 0.5  # 1/2!
        t3 = 1.0 / 6.0  # 1/3!
        for k in range(10):
            c2 += t2
            c3 += t3
            t2 *= -z / ((2 * k + 3) * (2 * k + 4))
            t3 *= -z / ((2 * k + 4) * (2 * k + 5))
        return c2, c3
    if z > 0.0:
        s = math.sqrt(z)
        return (1.0 - math.cos(s)) / z, (s - math.sin(s)) / (s * z)
    s = math.sqrt(-z)
    return (math.cosh(s) - 1.0) / (-z), (math.sinh(s) - s) / (s * -z)


@njit(cache=True)
def _kepler_kernel(r, v, dt, mu, r_out, v_out, ok):
    sqmu = math.sqrt(mu)
    for k in range(r.shape[0]):
        x, y, z = r[k, 0], r[k, 1], r[k, 2]
        vx, vy, vz = v[k, 0], v[k, 1], v[k, 2]
        if dt == 0.0:
            r_out[k, 0], r_out[k, 1], r_out[k, 2] = x, y, z
            v_out[k, 0], v_out[k, 1], v_out[k, 2] = vx, vy, vz
            ok[k] = True
            continue
        r0 = math.sqrt(x * x + y * y + z * z)
        rv = x * vx + y * vy + z * vz
        v2 = vx * vx + vy * vy + vz * vz
        alpha = 2.0 / r0 - v2 / mu
        sig0 = rv / sqmu
        if alpha > 1e-14:
            chi = sqmu * dt * alpha
        else:
            chi = sqmu * dt / r0
        conv = False
        rr = r0
        for _ in range(60):
            zz = alpha * chi * chi
            c2, c3 = _stumpff(zz)
            chi2 = chi * chi
            rr = chi2 * c2 + sig0 * chi * (1.0 - zz * c3) + r0 * (1.0 - zz * c2)
            f = sig0 * chi2 * c2 + (1.0 - alpha * r0) * chi2 * chi * c3 + r0 * chi - sqmu * dt
            step = f / rr
            chi -= step
            if abs(step) <= 1e-15 * max(abs(chi), 1e-300):
                conv = True
                break
        zz = alpha * chi * chi
        c2, c3 = _stumpff(zz)
        chi2 = chi * chi
        rr = chi2 * c2 + sig0 * chi * (1.0 - zz * c3) + r0 * (1.0 - zz * c2)
        ff = 1.0 - chi2 / r0 * c2
        gg = dt - chi2 * chi / sqmu * c3
        fd = sqmu / (rr * r0) * chi * (zz * c3 - 1.0)
        gd = 1.0 - chi2 / rr * c2
        r_out[k, 0] = ff * x + gg * vx
        r_out[k, 1] = ff * y + gg * vy
        r_out[k, 2] = ff * z + gg * vz
        v_out[k, 0] = fd * x + gd * vx
        v_out[k, 1] = fd * y + gd * vy
        v_out[k, 2] = fd * z + gd * vz
        ok[k] = conv


def kepler_propagator(mu_m3ps2: float = AC.MU_EARTH_M3PS2):
    """Exact two-body propagator (universal-variable Kepler solution, any conic):
    returns propagate(r_m, v_mps, dt_s) -> (r_m, v_mps) for arrays (n, 3)."""
    mu = float(mu_m3ps2)

    def propagate(r_m, v_mps, dt_s):
        r = np.ascontiguousarray(r_m, dtype=float)
        v = np.ascontiguousarray(v_mps, dtype=float)
        ro = np.empty_like(r)
        vo = np.empty_like(v)
        ok = np.empty(len(r), dtype=np.bool_)
        _kepler_kernel(r, v, float(dt_s), mu, ro, vo, ok)
        if not ok.all():
            raise RuntimeError(
                f"Kepler solver did not converge for {int((~ok).sum())} states (dt = {dt_s} s)"
            )
        return ro, vo

    return propagate


def astro_propagator(
    force_model: np.ndarray,
    table: np.ndarray,
    grid_s: float,
    t0_s: float = 0.0,
    max_step_s: float = 10.0,
    method: str = "rk4",
):
    """The project's integrator (`satavoid.astro.dynamics.propagate`) as a pc_3d propagator.

    force_model: `dynamics.force_model(...)`; table, grid_s: the Sun/Moon node table of the
    episode (`satavoid.astro.ephemeris`); t0_s: elapsed time of the states' epoch in that
    table. Each call advances by dt_s in sub-steps of at most max_step_s. The returned
    callable keeps the elapsed time between calls (one callable per pc_3d run)."""
    from satavoid.astro.dynamics import propagate as _propagate

    state = {"t": float(t0_s)}

    def propagate(r_m, v_mps, dt_s):
        dt = float(dt_s)
        if dt == 0.0:
            return np.array(r_m, float), np.array(v_mps, float)
        n = max(1, int(math.ceil(abs(dt) / max_step_s)))
        r, v = _propagate(
            r_m, v_mps, dt / n, n, table, grid_s, force_model, method=method, t0_s=state["t"]
        )
        state["t"] += dt
        return r, v

    return propagate


# ----------------------------------------------------------------------------- statistics
def binomial_interval(hits, trials, confidence: float = 0.95, method: str = "wilson"):
    """Two-sided confidence interval of a binomial proportion: "wilson" (score interval) or
    "clopper-pearson" (exact, conservative)."""
    from scipy import stats

    k = np.asarray(hits, dtype=float)
    n = np.asarray(trials, dtype=float)
    if method == "wilson":
        z = stats.norm.ppf(0.5 + 0.5 * confidence)
        p = k / n
        den = 1.0 + z * z / n
        centre = (p + z * z / (2.0 * n)) / den
        half = z / den * np.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n))
        return np.maximum(centre - half, 0.0), np.minimum(centre + half, 1.0)
    if method == "clopper-pearson":
        a = 1.0 - confidence
        lo = np.where(k > 0, stats.beta.ppf(a / 2.0, k, n - k + 1.0), 0.0)
        hi = np.where(k < n, stats.beta.ppf(1.0 - a / 2.0, k + 1.0, n - k), 1.0)
        return lo, hi
    raise RiskInputError(f"interval method must be 'wilson' or 'clopper-pearson', got {method!r}")


@dataclass(frozen=True)
class MonteCarloPc:
    """Result of `pc_3d`: estimate, confidence interval and the counts behind them."""

    pc: float
    ci_low: float
    ci_high: float
    hits: int
    trials: int
    confidence: float
    interval: str
    dt_s: float


# ----------------------------------------------------------------------------- sampling
def _state(x, name) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (6,):
        raise RiskInputError(f"{name} must be a 6-vector (r_m, v_mps), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise RiskInputError(f"{name} contains NaN or inf")
    return a


def _sampler(cov):
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    return V * np.sqrt(np.clip(w, 0.0, None))[None, :]


def _period_s(x, mu):
    r = np.linalg.norm(x[:3])
    energy = 0.5 * x[3:] @ x[3:] - mu / r
    if energy >= 0:
        return math.inf
    a = -mu / (2.0 * energy)
    return 2.0 * math.pi * math.sqrt(a**3 / mu)


def pc_3d(
    x1,
    cov1_6x6,
    x2,
    cov2_6x6,
    hbr_m: float,
    t_start_s: float,
    t_end_s: float,
    n_samples: int = 100_000,
    seed: int = 0,
    propagator=None,
    dt_s: float | None = None,
    batch_size: int = 25_000,
    confidence: float = 0.95,
    interval: str = "wilson",
    mu_m3ps2: float = AC.MU_EARTH_M3PS2,
) -> MonteCarloPc:
    """Monte Carlo Pc of one conjunction over a time window (see the module docstring).

    x1, x2: primary / secondary inertial states [r_m (3), v_mps (3)] at a common epoch (t = 0);
    cov1_6x6, cov2_6x6: their 6x6 covariances in that frame (m^2, m^2/s, m^2/s^2), positive
    semi-definite (CovarianceError naming "primary"/"secondary" otherwise). hbr_m: combined
    hard-body radius. [t_start_s, t_end_s]: the window, seconds after the epoch (e.g. TCA -/+
    a quarter period, or negative values when the epoch is TCA). n_samples: trials (pairs);
    seed: numpy Generator seed (same inputs and seed -> same result). propagator: see the
    module docstring (default `kepler_propagator(mu_m3ps2)`). dt_s: node spacing (default
    1/400 of the shorter orbital period, at most 1/8 of the window). Returns MonteCarloPc.
    """
    x1 = _state(x1, "x1")
    x2 = _state(x2, "x2")
    c1 = check_covariance(cov1_6x6, "primary", "cov1_6x6", size=6)
    c2 = check_covariance(cov2_6x6, "secondary", "cov2_6x6", size=6)
    for val, nm in ((hbr_m, "hbr_m"), (t_start_s, "t_start_s"), (t_end_s, "t_end_s")):
        if not np.isfinite(val):
            raise RiskInputError(f"{nm} must be finite, got {val}")
    if hbr_m < 0:
        raise RiskInputError(f"hbr_m must be >= 0, got {hbr_m}")
    if not t_end_s > t_start_s:
        raise RiskInputError(f"window must have t_end_s > t_start_s, got [{t_start_s}, {t_end_s}]")
    if int(n_samples) < 1:
        raise RiskInputError(f"n_samples must be >= 1, got {n_samples}")
    prop = propagator if propagator is not None else kepler_propagator(mu_m3ps2)
    span = t_end_s - t_start_s
    if dt_s is None:
        period = min(_period_s(x1, mu_m3ps2), _period_s(x2, mu_m3ps2))
        dt_s = min(period / NODES_PER_PERIOD, span / 8.0)
    if not dt_s > 0:
        raise RiskInputError(f"dt_s must be > 0, got {dt_s}")
    n_steps = max(1, int(math.ceil(span / dt_s)))
    dt = span / n_steps
    rng = np.random.default_rng(seed)
    L1 = _sampler(c1)
    L2 = _sampler(c2)
    R = float(hbr_m)
    hits = 0
    done = 0
    total = int(n_samples)
    while done < total:
        n = min(int(batch_size), total - done)
        s1 = x1 + rng.standard_normal((n, 6)) @ L1.T
        s2 = x2 + rng.standard_normal((n, 6)) @ L2.T
        r = np.concatenate([s1[:, :3], s2[:, :3]])
        v = np.concatenate([s1[:, 3:], s2[:, 3:]])
        r, v = prop(r, v, t_start_s)
        p0 = r[n:] - r[:n]
        w0 = v[n:] - v[:n]
        d0 = np.linalg.norm(p0, axis=1)
        hit = d0 <= R
        for _ in range(n_steps):
            r, v = prop(r, v, dt)
            p1 = r[n:] - r[:n]
            w1 = v[n:] - v[:n]
            d1 = np.linalg.norm(p1, axis=1)
            lower = (
                np.maximum(d0, d1)
                - np.linalg.norm(p1 - p0, axis=1)
                - _H_MAX * dt * (np.linalg.norm(w0, axis=1) + np.linalg.norm(w1, axis=1))
            )
            cand = (~hit) & (lower <= R * (1.0 + 1e-9) + 1e-9)
            if cand.any():
                idx = np.flatnonzero(cand)
                dmin, _ = segment_min_distance(p0[idx], w0[idx], p1[idx], w1[idx], dt)
                hit[idx[dmin <= R]] = True
            p0, w0, d0 = p1, w1, d1
        hits += int(hit.sum())
        done += n
    lo, hi = binomial_interval(hits, done, confidence, interval)
    return MonteCarloPc(
        pc=hits / done,
        ci_low=float(lo),
        ci_high=float(hi),
        hits=hits,
        trials=done,
        confidence=confidence,
        interval=interval,
        dt_s=dt,
    )
