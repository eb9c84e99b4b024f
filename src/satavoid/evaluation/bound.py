"""Provable lower bound on the delta-v needed to clear every collision-course object.

Derivation in docs/optimal.md. In short: linearise the agent's motion about its no-thrust
trajectory. For threat j with time of closest approach (TCA) t_j, the agent-minus-debris
position at t_j after an impulse dv at time t is b_j + Phi_j(t) dv, Phi_j(t) = d r(t_j) / d v(t)
(the state-transition block). Any trajectory that never comes closer than r_eff is in
particular at least r_eff away at t_j, so |b_j + Phi_j(t) dv| >= r_eff is necessary and

    |dv| >= (r_eff - |b_j|) / sigma_max(Phi_j(t))         (Bombardelli & Hernando-Ayuso 2015)

A thrust program a(t) spread over any schedule moves the agent at t_j by int Phi_j(t) a(t) dt,
of norm at most max_t sigma_max(Phi_j(t)) * int |a| dt; sigma_max(Phi_j(t)) decreases in t over
these horizons (checked in tests/test_bound.py), so the impulse at the first decision time
t0 = 0 is the best case and the bound holds for every controller. The episode bound is the
maximum over threats.

Phi_j is taken from the simulator's own physics core (`dynamics.advance`: Earth, J2, Sun, Moon,
the configured integrator on the env's step grid) by finite differences: three extra
propagations per threat, all threats of all blueprints in one batched propagation. Positions
at the TCA, which is off the integration grid, come from the same cubic Hermite interpolation
between samples that the env's collision check uses.

The finite-difference routine is shared with the `optimal` controller, which also asks for the
response to a burn held over a control step (`held_steps`) rather than an impulse.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.config import Params
from satavoid.scenario.blueprint import Blueprint

# sigma_max of the position-from-velocity block of near-circular relative motion grows with
# the lever arm tau = TCA - t up to tau ~ 0.88 orbit (Clohessy-Wiltshire; ~21 h at GEO), so
# the impulse at t = 0 is the best case for any TCA below this horizon. Beyond it the bound
# takes the sampled maximum over impulse times instead (docs/optimal.md).
MONOTONE_HORIZON_S = 12 * 3600.0


# ----------------------------------------------------------------------------- pure core
def single_threat_bound(b: np.ndarray, M: np.ndarray, r_eff: float) -> np.ndarray:
    """(r_eff - |b_j|)^+ / sigma_max(M_j) for each threat; b (k, 3), M (k, 3, 3)."""
    b = np.asarray(b, float).reshape(-1, 3)
    M = np.asarray(M, float).reshape(-1, 3, 3)
    if len(b) == 0:
        return np.zeros(0)
    gap = np.maximum(r_eff - np.linalg.norm(b, axis=-1), 0.0)
    smax = np.linalg.svd(M, compute_uv=False)[:, 0]
    return gap / smax


def impulse_bound(b: np.ndarray, M: np.ndarray, r_eff: float, margin: float = 0.0) -> float:
    """Episode bound: max over threats of the single-threat bound, times (1 - margin).

    Pure linear algebra (no physics): with free-space relative motion M = t_ca * I and the
    bound is exactly (r_eff - |b|) / t_ca.
    """
    per = single_threat_bound(b, M, r_eff)
    return float(per.max() * (1.0 - margin)) if len(per) else 0.0


# ----------------------------------------------------------------------------- finite differences
@dataclass
class Linearisation:
    """Per threat row: nominal geometry at its TCA and the position sensitivities.

    b: (n, 3) agent minus debris position at the TCA on the no-thrust trajectory;
    w: (n, 3) agent minus debris velocity there; M: (n, P, 3, 3), M[:, p] the derivative of
    the agent's position at the TCA with respect to the p-th perturbation (impulses first, in
    the order of `impulse_steps`, then burns held over the control steps `held_steps`; a held
    burn's derivative is per unit of delivered delta-v); N: (n, P, 3, 3) the same for the
    agent's velocity at the TCA.
    """

    b: np.ndarray
    w: np.ndarray
    M: np.ndarray
    N: np.ndarray


def _hermite(r0, v0, r1, v1, s, dt):
    s = s[:, None]
    s2, s3 = s * s, s * s * s
    h00, h10 = 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * dt
    h01, h11 = -2 * s3 + 3 * s2, (s3 - s2) * dt
    d00, d10 = (6 * s2 - 6 * s) / dt, 3 * s2 - 4 * s + 1
    d01, d11 = (-6 * s2 + 6 * s) / dt, 3 * s2 - 2 * s
    return (h00 * r0 + h10 * v0 + h01 * r1 + h11 * v1,
            d00 * r0 + d10 * v0 + d01 * r1 + d11 * v1)


def linearise(
    params: Params,
    agent_r: np.ndarray,
    agent_v: np.ndarray,
    debris_r: np.ndarray,
    debris_v: np.ndarray,
    t0_s: np.ndarray,
    tca_s: np.ndarray,
    tables: np.ndarray,
    fd_step_mps: float | None = None,
    impulse_steps: tuple[int, ...] = (0,),
    held_steps: tuple[int, ...] = (),
) -> Linearisation:
    """Finite-difference sensitivities of the agent's position at each threat's TCA.

    One row per threat: agent and debris states (n, 3) at elapsed time t0_s (n,) (a multiple
    of the integration step, as every env state is), the threat's TCA tca_s (n,) in elapsed
    time, and the episode's Sun/Moon node table tables (n, K, 12). Impulses are applied at
    integration step i after t0 (`impulse_steps`); held burns deliver their delta-v as a
    constant acceleration over control step m after t0 (`held_steps`), as the env does.
    """
    ph = params.physics
    h = float(fd_step_mps if fd_step_mps is not None else params.controllers.optimal.fd_step_mps)
    dt = ph.integration_step_s
    sub = ph.substeps
    ar, av = np.asarray(agent_r, float).reshape(-1, 3), np.asarray(agent_v, float).reshape(-1, 3)
    dr, dv = np.asarray(debris_r, float).reshape(-1, 3), np.asarray(debris_v, float).reshape(-1, 3)
    n = len(ar)
    P = len(impulse_steps) + len(held_steps)
    if n == 0:
        return Linearisation(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, P, 3, 3)),
                             np.zeros((0, P, 3, 3)))
    t0 = np.asarray(t0_s, float).reshape(n)
    tca = np.asarray(tca_s, float).reshape(n)
    tau = (tca - t0) / dt
    if (tau < 0).any():
        raise ValueError("a TCA lies before its decision time")
    i_lo = np.floor(tau + 1e-9).astype(np.int64)
    frac = np.clip(tau - i_lo, 0.0, 1.0)
    n_steps = int(i_lo.max()) + 1

    nb = 2 + 3 * P  # per row: debris, nominal agent, 3 perturbed agents per perturbation
    r = np.empty((n, nb, 3))
    v = np.empty((n, nb, 3))
    r[:, 0], v[:, 0] = dr, dv
    r[:, 1:], v[:, 1:] = ar[:, None], av[:, None]
    eye = np.eye(3)
    imp_at: dict[int, list[int]] = {}
    for p, i in enumerate(impulse_steps):
        imp_at.setdefault(int(i), []).append(p)
    held_at: dict[int, list[int]] = {}
    for q, m in enumerate(held_steps):
        held_at.setdefault(int(m), []).append(len(impulse_steps) + q)
    a_held = eye * (h / ph.control_interval_s)
    r_flat, v_flat = r.reshape(-1, 3), v.reshape(-1, 3)
    owner = np.repeat(np.arange(n, dtype=np.int64), nb)
    tab = np.ascontiguousarray(tables)
    method = D.METHODS[ph.integrator]
    fm = D.force_model_from(ph)
    acc = np.zeros((n, nb, 3))
    acc_flat = acc.reshape(-1, 3)
    s0r, s0v = np.empty_like(r), np.empty_like(v)
    s1r, s1v = np.empty_like(r), np.empty_like(v)
    t = t0.copy()
    for i in range(n_steps):
        for p in imp_at.get(i, ()):
            v[:, 2 + 3 * p:5 + 3 * p] += eye * h
        at = i_lo == i
        s0r[at], s0v[at] = r[at], v[at]
        if i % sub == 0:  # a new control step: switch the held burns
            acc[:] = 0.0
            for p in held_at.get(i // sub, ()):
                acc[:, 2 + 3 * p:5 + 3 * p] = a_held
        D.advance(r_flat, v_flat, owner, t, acc_flat, dt, tab, ph.ephemeris_grid_s, fm, method)
        t = t + dt
        s1r[at], s1v[at] = r[at], v[at]
    fr = np.repeat(frac, nb)
    pr, pv = _hermite(s0r.reshape(-1, 3), s0v.reshape(-1, 3), s1r.reshape(-1, 3),
                      s1v.reshape(-1, 3), fr, dt)
    pr, pv = pr.reshape(n, nb, 3), pv.reshape(n, nb, 3)
    b = pr[:, 1] - pr[:, 0]
    w = pv[:, 1] - pv[:, 0]
    # column k of M[:, p]: response to a unit perturbation along axis k
    diff = (pr[:, 2:] - pr[:, 1:2]).reshape(n, P, 3, 3) / h  # (n, P, k, i)
    diffv = (pv[:, 2:] - pv[:, 1:2]).reshape(n, P, 3, 3) / h
    return Linearisation(b=b, w=w, M=np.swapaxes(diff, -1, -2), N=np.swapaxes(diffv, -1, -2))


# ----------------------------------------------------------------------------- blueprints
def episode_table(params: Params, bp: Blueprint) -> np.ndarray:
    """The Sun/Moon table a BatchedCore builds for this blueprint (same call, same cache)."""
    ph = params.physics
    duration = params.env.max_steps * ph.control_interval_s + ph.control_interval_s
    return ephemeris_table(bp.epoch_utc, duration, ph.ephemeris_grid_s, params.ephemeris())


def threat_rows(params: Params, blueprints: list[Blueprint]):
    """Threats that can collide inside the episode: (episode, debris, tca) arrays."""
    horizon = params.env.max_steps * params.physics.control_interval_s
    ep, deb, tca = [], [], []
    for e, bp in enumerate(blueprints):
        for j, t in zip(bp.threat_index, bp.threat_tca_s):
            if 0.0 <= t <= horizon:
                ep.append(e)
                deb.append(int(j))
                tca.append(float(t))
    return (np.array(ep, np.int64), np.array(deb, np.int64), np.array(tca, float))


def threat_linearisation(params: Params, blueprints: list[Blueprint], t0_s: float = 0.0,
                         impulse_steps: tuple[int, ...] = (0,),
                         held_steps: tuple[int, ...] = (),
                         fd_step_mps: float | None = None):
    """(episode index (n,), Linearisation) for every threat of every blueprint.

    The decision time t0_s (a multiple of the integration step) defaults to the first
    decision time; for t0_s > 0 the no-thrust states are first propagated there.
    """
    ep, deb, tca = threat_rows(params, blueprints)
    keep = tca >= t0_s
    ep, deb, tca = ep[keep], deb[keep], tca[keep]
    if len(ep) == 0:
        return ep, linearise(params, *(np.zeros((0, 3)),) * 4, np.zeros(0), np.zeros(0),
                             np.zeros((0, 1, 12)), fd_step_mps, impulse_steps, held_steps)
    tables = np.stack([episode_table(params, blueprints[e]) for e in ep])
    ar = np.array([blueprints[e].agent_r_m for e in ep])
    av = np.array([blueprints[e].agent_v_mps for e in ep])
    dr = np.array([blueprints[e].debris_r_m[j] for e, j in zip(ep, deb)])
    dv = np.array([blueprints[e].debris_v_mps[j] for e, j in zip(ep, deb)])
    if t0_s > 0:
        ar, av, dr, dv = _coast(params, ar, av, dr, dv, t0_s, tables)
    lin = linearise(params, ar, av, dr, dv, np.full(len(ep), float(t0_s)), tca, tables,
                    fd_step_mps, impulse_steps, held_steps)
    return ep, lin


def _coast(params, ar, av, dr, dv, t_s, tables):
    ph = params.physics
    n_steps = int(round(t_s / ph.integration_step_s))
    if abs(n_steps * ph.integration_step_s - t_s) > 1e-9:
        raise ValueError("decision times must be multiples of physics.integration_step_s")
    n = len(ar)
    r = np.concatenate([ar, dr]).copy()
    v = np.concatenate([av, dv]).copy()
    owner = np.concatenate([np.arange(n), np.arange(n)]).astype(np.int64)
    acc = np.zeros_like(r)
    t = np.zeros(n)
    fm = D.force_model_from(ph)
    for _ in range(n_steps):
        D.advance(r, v, owner, t, acc, ph.integration_step_s, np.ascontiguousarray(tables),
                  ph.ephemeris_grid_s, fm, D.METHODS[ph.integrator])
        t = t + ph.integration_step_s
    return r[:n], v[:n], r[n:], v[n:]


def dv_bounds(params: Params, blueprints: list[Blueprint], chunk: int = 2000) -> np.ndarray:
    """dv_bound_mps for every blueprint (0 for those with no collision-course object)."""
    margin = params.controllers.optimal.bound_margin
    out = np.zeros(len(blueprints))
    for start in range(0, len(blueprints), chunk):
        part = blueprints[start:start + chunk]
        ep, lin = threat_linearisation(params, part)
        if len(ep) == 0:
            continue
        r_eff = np.array([part[e].r_eff_m for e in ep])
        gap = np.maximum(r_eff - np.linalg.norm(lin.b, axis=-1), 0.0)
        smax = np.linalg.svd(lin.M[:, 0], compute_uv=False)[:, 0]
        tca = threat_rows(params, part)[2]
        long = tca > MONOTONE_HORIZON_S
        if long.any():  # beyond the proven-monotone horizon: largest lever arm over [0, TCA]
            smax[long] = np.maximum(smax[long], _max_lever_arm(params, part, ep[long],
                                                               tca[long]))
        per = gap / smax * (1.0 - margin)
        np.maximum.at(out, start + ep, per)
    return out


def _max_lever_arm(params: Params, part: list[Blueprint], ep: np.ndarray, tca: np.ndarray,
                   samples: int = 97) -> np.ndarray:
    """max over impulse times in [0, TCA] of sigma_max(d r(TCA) / d v(t)), sampled."""
    dt = params.physics.integration_step_s
    out = np.zeros(len(ep))
    for i, (e, t) in enumerate(zip(ep, tca)):
        steps = tuple(np.unique(np.linspace(0, int(t // dt), samples).astype(int)).tolist())
        _, lin = threat_linearisation(params, [part[e]], impulse_steps=steps)
        rows = np.isclose(threat_rows(params, [part[e]])[2], t)
        out[i] = np.linalg.svd(lin.M[rows], compute_uv=False)[..., 0].max()
    return out


def dv_bound_mps(params: Params, blueprint: Blueprint) -> float:
    """Lower bound on the delta-v any controller needs to clear every collision-course object
    of this blueprint at no less than r_eff (docs/optimal.md)."""
    return float(dv_bounds(params, [blueprint])[0])


def lever_arm_sigmas(params: Params, blueprint: Blueprint, steps: np.ndarray) -> np.ndarray:
    """sigma_max(d r(TCA_j) / d v(t)) for impulses at integration steps `steps` after t = 0.

    Shape (threats, len(steps)): the lever-arm profile behind the spread-burn argument.
    """
    steps = tuple(int(s) for s in np.atleast_1d(steps))
    ep, lin = threat_linearisation(params, [blueprint], impulse_steps=steps)
    if len(ep) == 0:
        return np.zeros((0, len(steps)))
    return np.linalg.svd(lin.M, compute_uv=False)[..., 0]


__all__ = ["dv_bound_mps", "dv_bounds", "impulse_bound", "single_threat_bound", "linearise",
           "threat_linearisation", "Linearisation", "lever_arm_sigmas", "episode_table",
           "threat_rows"]
