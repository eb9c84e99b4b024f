"""Propagation benchmark: our batched physics core against the paper's own design.

One episode of 101 bodies (the agent plus 100 debris, seeded, near GEO), no thrust.

ours       satavoid.astro.dynamics.propagate: RK4, 10 s steps, J2 + Sun + Moon, Sun/Moon from
           one ERFA table per episode on an 1800 s grid (ephemeris_table, built inside the
           timed region) and cubic Hermite interpolation inside the numba step kernel.
reference  the paper's design: semi-implicit Euler at 1 s (Eq. 3), three astropy
           get_body_barycentric calls (earth, sun, moon) per 1 s step, and a Python loop over
           the bodies evaluating Eq. (2) (two-body + Sun + Moon with the indirect term, no J2)
           per object with numpy.

Speed: simulated seconds per wall second, median over repeats; the ratio ours / reference.

Accuracy, against a DOP853 (rtol 1e-13) "truth" with J2 + Sun + Moon whose Sun/Moon positions
are a 120 s cubic spline of direct astropy get_body_barycentric calls (independent of our
ephemeris module); error = max over the 101 bodies of |r - r_truth|:
  * common horizon: both methods at the span the reference covers (default 1800 s); the
    reference is also compared with DOP853 of its own Eq. (2) model, which separates its
    integration error from the J2 it leaves out;
  * equal wall time: the span ours covers in the wall time the reference needs for its span
    (capped by --max-equal-span-days), and ours' error against the truth at that span.

Run: .venv/bin/python benchmarks/propagation.py   (about a minute on 2 cores)
Writes benchmarks/results/propagation.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from astropy import units as u
from astropy.coordinates import get_body_barycentric, solar_system_ephemeris
from astropy.time import Time
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from satavoid.astro import constants as C
from satavoid.astro import dynamics as D
from satavoid.astro import ephemeris as E

EPOCH = "2024-12-03T00:00:00"
GRID_S = 1800.0
MU = C.MU_EARTH_M3PS2
OUT = Path(__file__).resolve().parent / "results" / "propagation.json"


# ----------------------------------------------------------------------------- scenario
def scenario(n_debris: int = 100, seed: int = 20260101):
    """Agent in a slightly inclined GEO slot plus n_debris seeded near-GEO objects."""
    rng = np.random.default_rng(seed)
    r_agent = np.array([C.R_GEO_M, 0.0, 0.0])
    v_agent = np.sqrt(MU / C.R_GEO_M) * np.array([0.0, np.cos(0.05), np.sin(0.05)])
    radius = C.R_GEO_M + rng.uniform(-50e3, 50e3, n_debris)
    lon = rng.uniform(-0.03, 0.03, n_debris)  # +- 1.7 deg around the slot
    tilt = rng.uniform(-0.15, 0.15, n_debris)  # inclination, node at the debris' longitude
    p = np.stack([np.cos(lon), np.sin(lon), np.zeros(n_debris)], axis=1)
    east = np.stack([-np.sin(lon), np.cos(lon), np.zeros(n_debris)], axis=1)
    north = np.array([0.0, 0.0, 1.0])
    t = np.cos(tilt)[:, None] * east + np.sin(tilt)[:, None] * north
    r = radius[:, None] * p
    v = np.sqrt(MU / radius)[:, None] * t + rng.normal(0.0, 5.0, (n_debris, 3))
    return np.vstack([r_agent, r]), np.vstack([v_agent, v])


# ----------------------------------------------------------------------------- ours
def run_ours(r0, v0, span_s, dt_s=10.0):
    """Wall time of one episode: ephemeris table (astropy, once) + RK4 propagation."""
    E._cached_table.cache_clear()  # pay the per-episode astropy call every repeat
    t0 = time.perf_counter()
    table = E.ephemeris_table(EPOCH, span_s, GRID_S)
    t1 = time.perf_counter()
    r, v = D.propagate(r0, v0, dt_s, int(round(span_s / dt_s)), table, GRID_S, D.force_model())
    t2 = time.perf_counter()
    return r, v, t2 - t0, t2 - t1


# ----------------------------------------------------------------------------- paper's design
def eq2(r, r_sun, r_moon):
    """Paper Eq. (2) for one object: two-body + Moon + Sun third-body with the indirect term."""
    a = -MU * r / np.linalg.norm(r) ** 3
    for mu_b, s in ((C.MU_MOON_M3PS2, r_moon), (C.MU_SUN_M3PS2, r_sun)):
        d = s - r
        a = a + mu_b * (d / np.linalg.norm(d) ** 3 - s / np.linalg.norm(s) ** 3)
    return a


def reference_breakdown(r0, v0, n_steps=300, dt_s=1.0):
    """ms per reference step spent in the three astropy calls and in the per-object loop."""
    epoch = Time(EPOCH, scale="utc")
    t0 = time.perf_counter()
    with solar_system_ephemeris.set("builtin"):
        for k in range(n_steps):
            t = epoch + (k * dt_s) * u.s
            earth = get_body_barycentric("earth", t).xyz.to_value(u.m)
            sun = get_body_barycentric("sun", t).xyz.to_value(u.m) - earth
            moon = get_body_barycentric("moon", t).xyz.to_value(u.m) - earth
    t1 = time.perf_counter()
    r = [x.copy() for x in np.asarray(r0, float)]
    v = [x.copy() for x in np.asarray(v0, float)]
    for _ in range(n_steps):
        for i in range(len(r)):
            v[i] = v[i] + eq2(r[i], sun, moon) * dt_s
            r[i] = r[i] + v[i] * dt_s
    t2 = time.perf_counter()
    return 1e3 * (t1 - t0) / n_steps, 1e3 * (t2 - t1) / n_steps


def run_reference(r0, v0, span_s, dt_s=1.0):
    """Semi-implicit Euler (Eq. 3) with three astropy calls per step and a per-object loop."""
    epoch = Time(EPOCH, scale="utc")
    r = [x.copy() for x in np.asarray(r0, float)]
    v = [x.copy() for x in np.asarray(v0, float)]
    t0 = time.perf_counter()
    with solar_system_ephemeris.set("builtin"):
        for k in range(int(round(span_s / dt_s))):
            t = epoch + (k * dt_s) * u.s
            earth = get_body_barycentric("earth", t).xyz.to_value(u.m)
            sun = get_body_barycentric("sun", t).xyz.to_value(u.m) - earth
            moon = get_body_barycentric("moon", t).xyz.to_value(u.m) - earth
            for i in range(len(r)):
                v[i] = v[i] + eq2(r[i], sun, moon) * dt_s
                r[i] = r[i] + v[i] * dt_s
    return np.array(r), np.array(v), time.perf_counter() - t0


# ----------------------------------------------------------------------------- DOP853 truth
def astropy_splines(span_s, step_s=120.0):
    grid = np.arange(0.0, span_s + 10 * step_s, step_s)
    times = Time(EPOCH, scale="utc") + grid * u.s
    with solar_system_ephemeris.set("builtin"):
        e = get_body_barycentric("earth", times).xyz.to_value(u.m).T
        s = get_body_barycentric("sun", times).xyz.to_value(u.m).T
        m = get_body_barycentric("moon", times).xyz.to_value(u.m).T
    return CubicSpline(grid, s - e), CubicSpline(grid, m - e)


def truth(r0, v0, span_s, splines, j2=True):
    """DOP853, rtol 1e-13, of two-body (+ J2) + Sun + Moon, all bodies at once."""
    sun, moon = splines
    n = len(r0)

    def rhs(t, y):
        r = y[: 3 * n].reshape(n, 3)
        rn = np.linalg.norm(r, axis=1, keepdims=True)
        a = -MU * r / rn**3
        if j2:
            f = 1.5 * C.J2_EARTH * MU * C.R_EARTH_M**2 / rn**5
            zz = 5.0 * (r[:, 2:3] / rn) ** 2
            a = a + f * r * np.hstack([zz - 1.0, zz - 1.0, zz - 3.0])
        for mu_b, body in ((C.MU_SUN_M3PS2, sun), (C.MU_MOON_M3PS2, moon)):
            s = body(t)
            d = s - r
            a = a + mu_b * (
                d / np.linalg.norm(d, axis=1, keepdims=True) ** 3 - s / np.linalg.norm(s) ** 3
            )
        return np.concatenate([y[3 * n :], a.ravel()])

    y0 = np.concatenate([np.ravel(r0), np.ravel(v0)])
    sol = solve_ivp(rhs, (0.0, span_s), y0, method="DOP853", rtol=1e-13, atol=1e-9, max_step=60.0)
    if not sol.success:
        raise RuntimeError(sol.message)
    return sol.y[: 3 * n, -1].reshape(n, 3)


def own_model_reference(r0, v0, span_s):
    """DOP853, rtol 1e-13, of OUR force model (dynamics.acceleration with our ephemeris
    table), one solve per node interval since the Hermite table is only C1 at the nodes."""
    table = E.ephemeris_table(EPOCH, span_s, GRID_S)
    fm = D.force_model()
    n = len(r0)

    def rhs(t, y):
        e = D.interpolate(table, GRID_S, t)[0]
        return np.concatenate([y[3 * n :], D.acceleration(y[: 3 * n].reshape(n, 3), e, fm).ravel()])

    y = np.concatenate([np.ravel(r0), np.ravel(v0)])
    edges = np.append(np.arange(0.0, span_s, GRID_S), span_s)
    for a, b in zip(edges[:-1], edges[1:]):
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-13, atol=1e-9, max_step=100.0)
        if not sol.success:
            raise RuntimeError(sol.message)
        y = sol.y[:, -1]
    return y[: 3 * n].reshape(n, 3)


def max_err(r, ref):
    e = np.linalg.norm(np.asarray(r) - ref, axis=1)
    return float(e.max()), float(e[0])


# ----------------------------------------------------------------------------- main
def machine():
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import astropy
    import numba
    import scipy

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "gpu": None,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "numba": numba.__version__,
        "scipy": scipy.__version__,
        "astropy": astropy.__version__,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--debris", type=int, default=100)
    ap.add_argument("--ours-span", type=float, default=86400.0, help="simulated s per repeat")
    ap.add_argument("--ref-span", type=float, default=1800.0, help="simulated s per repeat")
    ap.add_argument("--repeats", type=int, default=5, help="repeats of ours")
    ap.add_argument("--ref-repeats", type=int, default=3, help="repeats of the reference")
    ap.add_argument("--max-equal-span-days", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)

    r0, v0 = scenario(args.debris)
    n_bodies = len(r0)
    print(
        f"{n_bodies} bodies, epoch {EPOCH}; ours RK4 10 s J2+Sun+Moon, reference "
        f"semi-implicit Euler 1 s with astropy per step",
        flush=True,
    )

    # warm-up: numba cache load / compile, astropy first-call costs
    run_ours(r0, v0, 600.0)
    run_reference(r0[:2], v0[:2], 5.0)

    ours = [run_ours(r0, v0, args.ours_span) for _ in range(args.repeats)]
    wall_ours = statistics.median(o[2] for o in ours)
    wall_ours_prop = statistics.median(o[3] for o in ours)
    rate_ours = args.ours_span / wall_ours
    rate_ours_prop = args.ours_span / wall_ours_prop
    print(
        f"ours: {args.ours_span:.0f} s simulated in {wall_ours:.3f} s wall (median of "
        f"{args.repeats}) = {rate_ours:,.0f} sim s / wall s",
        flush=True,
    )

    refs = [run_reference(r0, v0, args.ref_span) for _ in range(args.ref_repeats)]
    wall_ref = statistics.median(o[2] for o in refs)
    ms_astropy, ms_loop = reference_breakdown(r0, v0)
    rate_ref = args.ref_span / wall_ref
    print(
        f"reference: {args.ref_span:.0f} s simulated in {wall_ref:.3f} s wall (median of "
        f"{args.ref_repeats}) = {rate_ref:,.1f} sim s / wall s; per step {ms_astropy:.2f} ms "
        f"astropy + {ms_loop:.2f} ms per-object loop",
        flush=True,
    )

    # accuracy at the common horizon (the reference's span)
    h = args.ref_span
    spl_h = astropy_splines(h)
    truth_h = truth(r0, v0, h, spl_h)
    paper_model_h = truth(r0, v0, h, spl_h, j2=False)
    r_ours_h = run_ours(r0, v0, h)[0]
    err_ours_h = max_err(r_ours_h, truth_h)
    err_ref_h = max_err(refs[0][0], truth_h)
    err_ref_own_h = max_err(refs[0][0], paper_model_h)
    err_ours_own_h = max_err(r_ours_h, own_model_reference(r0, v0, h))

    # accuracy at equal wall time: the span ours covers in the reference's wall time
    eq_span_uncapped = rate_ours * wall_ref
    eq_span = min(eq_span_uncapped, args.max_equal_span_days * 86400.0)
    eq_span = float(np.floor(eq_span / 10.0) * 10.0)
    r_ours_eq, _, wall_ours_eq, _ = run_ours(r0, v0, eq_span)
    truth_eq = truth(r0, v0, eq_span, astropy_splines(eq_span))
    err_ours_eq = max_err(r_ours_eq, truth_eq)
    ours_day = ours[0][0]
    truth_day = truth(r0, v0, args.ours_span, astropy_splines(args.ours_span))
    err_ours_day = max_err(ours_day, truth_day)

    ratio = rate_ours / rate_ref
    rows = [
        ("method", "ours (RK4 10 s, J2+Sun+Moon)", "paper design (Euler 1 s, astropy/step)"),
        ("sim s / wall s (median)", f"{rate_ours:,.0f}", f"{rate_ref:,.1f}"),
        ("  propagation only", f"{rate_ours_prop:,.0f}", "-"),
        ("wall s per sim day", f"{86400 / rate_ours:.3f}", f"{86400 / rate_ref:,.0f}"),
        (f"max error at {h:.0f} s vs truth (m)", f"{err_ours_h[0]:.2e}", f"{err_ref_h[0]:.1f}"),
        (
            f"  vs own-model DOP853 at {h:.0f} s (m)",
            f"{err_ours_own_h[0]:.2e}",
            f"{err_ref_own_h[0]:.1f}",
        ),
        (
            f"span in {wall_ref:.1f} s wall (ours capped)",
            f"{eq_span / 86400:.1f} d (of {eq_span_uncapped / 86400:.1f} d)",
            f"{h:.0f} s",
        ),
        ("wall s used for that span", f"{wall_ours_eq:.2f}", f"{wall_ref:.2f}"),
        ("max error at that span (m)", f"{err_ours_eq[0]:.2e}", f"{err_ref_h[0]:.1f}"),
        (f"max error at {args.ours_span:.0f} s (m)", f"{err_ours_day[0]:.2e}", "-"),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print()
    for a, b, c in rows:
        print(f"{a:<{w0}}  {b:>{w1}}  {c}")
    print(f"\nspeed ratio ours / paper design: {ratio:,.0f}x (goal >= 100x)")

    result = {
        "machine": machine(),
        "scenario": {"epoch_utc": EPOCH, "bodies": n_bodies, "debris": args.debris},
        "ours": {
            "method": "rk4",
            "dt_s": 10.0,
            "force_model": "two-body + J2 + Sun + Moon",
            "ephemeris": f"astropy once per episode, Hermite grid {GRID_S:.0f} s",
            "span_s": args.ours_span,
            "repeats": args.repeats,
            "wall_s_median": wall_ours,
            "wall_s_propagation_only_median": wall_ours_prop,
            "sim_s_per_wall_s": rate_ours,
            "sim_s_per_wall_s_propagation_only": rate_ours_prop,
        },
        "reference": {
            "method": "semi_implicit_euler",
            "dt_s": 1.0,
            "force_model": "paper Eq. (2): two-body + Sun + Moon (no J2)",
            "ephemeris": "3 astropy get_body_barycentric calls per step",
            "per_object": "python loop, numpy",
            "span_s": args.ref_span,
            "repeats": args.ref_repeats,
            "wall_s_median": wall_ref,
            "sim_s_per_wall_s": rate_ref,
            "ms_per_step_astropy": ms_astropy,
            "ms_per_step_object_loop": ms_loop,
        },
        "speed_ratio": ratio,
        "accuracy": {
            "truth": "DOP853 rtol 1e-13, two-body + J2 + Sun + Moon, astropy 120 s spline",
            "metric": "max over bodies of |r - r_truth| (m); agent's error in *_agent_m",
            "common_horizon_s": h,
            "ours_at_common_horizon_m": err_ours_h[0],
            "ours_at_common_horizon_agent_m": err_ours_h[1],
            "reference_at_common_horizon_m": err_ref_h[0],
            "reference_at_common_horizon_agent_m": err_ref_h[1],
            "ours_vs_own_model_at_common_horizon_m": err_ours_own_h[0],
            "reference_vs_own_model_at_common_horizon_m": err_ref_own_h[0],
            "equal_wall_time_s": wall_ref,
            "ours_span_in_equal_wall_time_uncapped_s": eq_span_uncapped,
            "ours_span_in_equal_wall_time_s": eq_span,
            "ours_wall_for_that_span_s": wall_ours_eq,
            "ours_at_equal_wall_time_span_m": err_ours_eq[0],
            "ours_at_ours_span_m": err_ours_day[0],
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
