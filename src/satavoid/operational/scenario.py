"""Operational events: a GEO agent in its slot, 1-3 threats, and their CDM sequences.

Timeline (elapsed seconds from `operational.epoch_utc`, the first CDM): CDM k at
t_k = k * cdm_interval (k = 0 .. K-1, K = warning / cdm_interval), TCA at t = warning,
the episode ends end_after_tca later. Every CDM gives both objects' positions at TCA and
their RTN covariances (sigma per axis shrinking with the time to TCA, `sigma_rtn_m`).

Generation of one event (per-event random stream `rng([seed, index])`, so results do not
depend on the chunking):
1. agent truth: an equatorial geosynchronous orbit at a uniform right ascension (slot
   longitude = right ascension - Earth rotation angle at the epoch), radius corrected for
   J2 (`geosynchronous_radius_m`), propagated by the core (RK4, J2, Sun, Moon) with its STM
   to the CDM times and TCA (`satavoid.risk.stm.propagate_with_stm`).
2. relative velocity at TCA: speed log-uniform in [v_rel_min, v_rel_max]; the threat's
   velocity is the agent's rotated by the angle that gives this speed (same energy: a
   GEO-crossing orbit, never hyperbolic) about the axis cos(a) R + sin(a) N, a uniform
   (a = 0: an inclined crosser, a = 90 deg: an eccentric one).
3. first CDM: the agent's mean = truth - e_a, e_a ~ N(0, C_a0); the threat's mean = agent's
   mean + d, d in the conjunction plane with Mahalanobis radius k (combined first-CDM plane
   covariance), k^2 uniform in [0, nominal_miss_sigma_max^2] (so ln Pc is about uniform:
   Pc ~ Pc_peak exp(-k^2 / 2)) and a uniform direction; the threat's
   truth = its mean + e_t, e_t ~ N(0, C_t0). So truth - mean ~ N(0, C_0) for both objects.
4. later CDMs: mean = truth + N(0, C_k) per object, independent across CDMs.
5. the threat's true trajectory over TCA +- collision_window (the core, backwards then
   forwards), kept for the outcome check of every controller (debris do not manoeuvre).
CDM velocities are the true ones (the 2-D Pc does not use velocity uncertainty).

Several threats (`operational.n_threats` = [lo, hi], the count drawn per event): every
threat of an event has the same TCA (t = warning) and the agent's CDM means and covariance
are shared (one orbit determination of the agent), but each threat has its own relative
speed, crossing axis, first-CDM miss, truth, CDM noise, covariance, Pc and true trajectory
(steps 2-5 per threat). Threat 1 (slot 0) uses exactly the draws above, so the events of
[1, 1] do not change; the count is drawn from the independent stream rng([seed, index, 1])
(no draw when lo = hi) and threat j >= 2 from rng([seed, index, 1, j - 1]). Arrays have
hi threat slots; slots beyond an event's count are generated but inactive (`active`,
Pc 0). The event's risk is the combined Pc 1 - prod(1 - Pc_i) (`combined_pc`).
"""

from __future__ import annotations

from dataclasses import dataclass

import erfa
import numpy as np
from astropy.time import Time

from satavoid.astro import constants as AC
from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.risk.covariance import rtn_to_inertial
from satavoid.risk.pc import pc_foster
from satavoid.risk.stm import propagate_with_stm

EPHEMERIS_GRID_S = 1800.0
# the order of the per-event draws is part of the reproducibility contract
_N_FIXED_DRAWS = 5  # slot angle, log speed, rotation-axis angle, miss radius, miss angle
_N_THREAT_DRAWS = 4  # threats 2, 3: log speed, rotation-axis angle, miss radius, miss angle


@dataclass(frozen=True)
class Timeline:
    dt_s: float
    t_cdm_s: np.ndarray  # (K,)
    t_tca_s: float
    t_end_s: float
    window_s: float  # collision window half-width

    @property
    def n_cdm(self) -> int:
        return len(self.t_cdm_s)

    def step(self, t_s: float) -> int:
        return int(round(t_s / self.dt_s))


def timeline(cfg) -> Timeline:
    k = int(round(cfg.warning_h / cfg.cdm_interval_h))
    t_cdm = np.arange(k) * cfg.cdm_interval_h * 3600.0
    return Timeline(float(cfg.integration_step_s), t_cdm, cfg.warning_h * 3600.0,
                    (cfg.warning_h + cfg.end_after_tca_h) * 3600.0,
                    cfg.collision_window_h * 3600.0)


def sigma_rtn_m(first_m, floor_m, t_to_tca_s, warning_s, alpha) -> np.ndarray:
    """1-sigma RTN position (..., 3) at times to TCA (...,): floor + (first - floor)
    (t_to_tca / warning)^alpha (the first CDM has sigma_first, the sigma tends to the floor
    at TCA, monotone in between)."""
    f = np.asarray(first_m, float)
    lo = np.asarray(floor_m, float)
    x = (np.asarray(t_to_tca_s, float) / warning_s) ** alpha
    return lo + (f - lo) * x[..., None]


def geosynchronous_radius_m() -> float:
    """Radius of the equatorial circular orbit whose angular rate is the Earth's sidereal
    rate with J2: w^2 r = mu / r^2 (1 + 1.5 J2 (Re / r)^2) (fixed point)."""
    w = 2.0 * np.pi / AC.SIDEREAL_DAY_S
    r = AC.R_GEO_M
    for _ in range(50):
        r = (AC.MU_EARTH_M3PS2 * (1.0 + 1.5 * AC.J2_EARTH * (AC.R_EARTH_M / r) ** 2)
             / w**2) ** (1.0 / 3.0)
    return float(r)


def earth_rotation_angle_rad(epoch_utc: str) -> float:
    t = Time(epoch_utc, format="isot", scale="utc")
    return float(erfa.era00(t.ut1.jd1, t.ut1.jd2))


def _rotate(v, axis, angle):
    """Rodrigues rotation of v (n, 3) about unit axis (n, 3) by angle (n,)."""
    c = np.cos(angle)[:, None]
    s = np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, -1, keepdims=True) * (1 - c)


def plane_axes(v_rel, r_hint, n_hint):
    """Two in-plane unit vectors (n, 2, 3) normal to v_rel: x along r_hint projected (or
    n_hint when r_hint is nearly along v_rel), y = z x x."""
    z = v_rel / np.linalg.norm(v_rel, axis=-1, keepdims=True)
    h = np.where((np.abs(np.sum(r_hint * z, -1)) > 0.99)[:, None], n_hint, r_hint)
    x = h - np.sum(h * z, -1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    return np.stack([x, np.cross(z, x)], axis=1)


def combined_pc(pc_threats, axis: int = 1) -> np.ndarray:
    """Combined Pc 1 - prod(1 - Pc_i) over `axis` (inactive threats carry Pc 0), computed
    as c <- c + (1 - c) Pc_i (no cancellation for small Pc; exactly Pc_1 for one threat;
    never below any Pc_i)."""
    p = np.moveaxis(np.asarray(pc_threats, float), axis, 0)
    c = p[0].copy()
    for q in p[1:]:
        c = np.maximum(c + (1.0 - c) * q, q)
    return c


@dataclass
class Events:
    """A batch of operational events (N events, M threat slots, K CDMs); SI units, ECI
    (GCRS axes). Threat slot 0 is always active; slot j is active where j < n_threats."""

    index: np.ndarray  # (N,) event numbers
    tl: Timeline
    slot_lon_deg: np.ndarray  # (N,)
    n_threats: np.ndarray  # (N,) threats of each event
    speed_mps: np.ndarray  # (N, M) relative speed at TCA per threat
    miss_sigma: np.ndarray  # (N, M) nominal (first-CDM) Mahalanobis miss radius
    agent_r_cdm: np.ndarray  # (N, K, 3) agent truth at CDM times (no manoeuvre)
    agent_v_cdm: np.ndarray
    agent_r_tca: np.ndarray  # (N, 3) agent truth at TCA (no manoeuvre)
    agent_v_tca: np.ndarray
    threat_r_tca: np.ndarray  # (N, M, 3) threat truth at TCA
    threat_v_tca: np.ndarray
    stm_rv: np.ndarray  # (N, K, 3, 3) d r_agent(TCA) / d v_agent(t_k)
    mean_agent: np.ndarray  # (N, K, 3) CDM means of the agent's TCA position
    mean_threat: np.ndarray  # (N, M, K, 3)
    cov_agent: np.ndarray  # (N, K, 3, 3) ECI position covariances at TCA
    cov_threat: np.ndarray  # (N, M, K, 3, 3)
    pc_threat: np.ndarray  # (N, M, K) 2-D Pc of each threat's CDM (no manoeuvre; 0 inactive)
    threat_r_win: np.ndarray  # (W, N, M, 3) threat truth on the collision window nodes
    threat_v_win: np.ndarray

    @property
    def n(self) -> int:
        return len(self.index)

    @property
    def n_slots(self) -> int:
        return self.threat_r_tca.shape[1]

    @property
    def active(self) -> np.ndarray:  # (N, M) bool
        return np.arange(self.n_slots)[None] < self.n_threats[:, None]

    @property
    def pc(self) -> np.ndarray:  # (N, K) combined Pc of each CDM time (no manoeuvre)
        return combined_pc(self.pc_threat, axis=1)

    @property
    def r_rel(self) -> np.ndarray:  # (N, M, K, 3) CDM miss vectors, threat - agent
        return self.mean_threat - self.mean_agent[:, None]

    @property
    def v_rel(self) -> np.ndarray:  # (N, M, 3)
        return self.threat_v_tca - self.agent_v_tca[:, None]

    @property
    def cov(self) -> np.ndarray:  # (N, M, K, 3, 3) combined per threat
        return self.cov_agent[:, None] + self.cov_threat


def _draws(seed: int, index: np.ndarray, k: int) -> np.ndarray:
    """Per-event random numbers (N, 5 + 6 + 6 K): 5 uniforms, then standard normals."""
    out = np.empty((len(index), _N_FIXED_DRAWS + 6 + 6 * k))
    for i, e in enumerate(index):
        g = np.random.default_rng([int(seed), int(e)])
        out[i, :_N_FIXED_DRAWS] = g.random(_N_FIXED_DRAWS)
        out[i, _N_FIXED_DRAWS:] = g.standard_normal(6 + 6 * k)
    return out


def _threat_draws(seed: int, index: np.ndarray, k: int, n_threats) -> tuple:
    """The counts (N,) and the draws of threats 2..hi (N, hi - 1, 4 + 3 + 3 K) from their
    own streams (independent of threat 1's)."""
    lo, hi = int(n_threats[0]), int(n_threats[1])
    count = np.full(len(index), lo, np.int64)
    extra = np.empty((len(index), hi - 1, _N_THREAT_DRAWS + 3 + 3 * k))
    for i, e in enumerate(index):
        if hi > lo:
            count[i] = np.random.default_rng([int(seed), int(e), 1]).integers(lo, hi + 1)
        for j in range(hi - 1):
            g = np.random.default_rng([int(seed), int(e), 1, j + 1])
            extra[i, j, :_N_THREAT_DRAWS] = g.random(_N_THREAT_DRAWS)
            extra[i, j, _N_THREAT_DRAWS:] = g.standard_normal(3 + 3 * k)
    return count, extra


def generate(cfg, index, fm=None) -> Events:
    """The events `index` (array of event numbers) of the operational profile `cfg`
    (`OperationalConfig`). fm: force model (default J2 + Sun + Moon)."""
    index = np.asarray(index, dtype=np.int64)
    tl = timeline(cfg)
    K, N = tl.n_cdm, len(index)
    fm = D.force_model() if fm is None else fm
    table = ephemeris_table(cfg.epoch_utc, tl.t_end_s + tl.dt_s, EPHEMERIS_GRID_S)
    u = _draws(cfg.seed, index, K)
    z = u[:, _N_FIXED_DRAWS:]
    count, extra = _threat_draws(cfg.seed, index, K, cfg.n_threats)
    # 1. agent truth with its STM
    ra = u[:, 0] * 2.0 * np.pi
    rg = geosynchronous_radius_m()
    w = 2.0 * np.pi / AC.SIDEREAL_DAY_S
    r0 = rg * np.stack([np.cos(ra), np.sin(ra), np.zeros(N)], 1)
    v0 = rg * w * np.stack([-np.sin(ra), np.cos(ra), np.zeros(N)], 1)
    slot = np.degrees(ra - earth_rotation_angle_rad(cfg.epoch_utc)) % 360.0
    t_out = np.concatenate([tl.t_cdm_s, [tl.t_tca_s]])
    traj = propagate_with_stm(r0, v0, t_out, table, EPHEMERIS_GRID_S, fm, tl.dt_s)
    r_cdm = np.swapaxes(traj.r_m[:K], 0, 1)
    v_cdm = np.swapaxes(traj.v_mps[:K], 0, 1)
    r_a, v_a = traj.r_m[K], traj.v_mps[K]
    phi_k = np.swapaxes(traj.phi[:K], 0, 1)  # (N, K, 6, 6) Phi(t_k, 0)
    phi_t = traj.phi[K]  # (N, 6, 6) Phi(TCA, 0)
    # Phi(TCA, t_k) = Phi(TCA, 0) Phi(t_k, 0)^-1  <=>  Phi(t_k)^T X^T = Phi(TCA)^T
    xt = np.linalg.solve(np.swapaxes(phi_k, -1, -2),
                         np.broadcast_to(np.swapaxes(phi_t, -1, -2)[:, None], phi_k.shape))
    stm_rv = np.swapaxes(xt, -1, -2)[..., :3, 3:]
    basis = D.rtn_basis(r_a, v_a)  # rows R, T, N
    vmag = np.linalg.norm(v_a, axis=-1)
    # covariances (RTN axes of each object's true TCA state)
    to_tca = tl.t_tca_s - tl.t_cdm_s
    warn = tl.t_tca_s
    sa = sigma_rtn_m(cfg.agent_sigma_first_rtn_m, cfg.agent_sigma_floor_rtn_m, to_tca, warn,
                     cfg.sigma_alpha)  # (K, 3)
    st = sigma_rtn_m(cfg.threat_sigma_first_rtn_m, cfg.threat_sigma_floor_rtn_m, to_tca, warn,
                     cfg.sigma_alpha)

    def cov_eci(sig, r, v):
        d = np.zeros((K, 3, 3))
        d[:, np.arange(3), np.arange(3)] = sig**2
        return rtn_to_inertial(np.broadcast_to(d, (N, K, 3, 3)),
                               np.broadcast_to(r[:, None], (N, K, 3)),
                               np.broadcast_to(v[:, None], (N, K, 3)))

    cov_a = cov_eci(sa, r_a, v_a)
    la = np.linalg.cholesky(cov_a)
    za = z[:, 0:3]
    zk = z[:, 6:].reshape(N, K, 6)  # CDM k >= 1 noise (k = 0 column unused)
    # 3. (agent) first CDM and later CDMs
    m_a0 = r_a - np.einsum("nij,nj->ni", la[:, 0], za)
    mean_a = r_a[:, None] + np.einsum("nkij,nkj->nki", la, zk[..., 0:3])
    mean_a[:, 0] = m_a0

    def threat(u_speed, u_axis, u_rad, u_ang, zt, ztk):
        """Steps 2-4 for one threat slot (the operations and their order of the one-threat
        generator: slot 0 reproduces it bit for bit)."""
        speed = np.exp(np.log(cfg.v_rel_min_mps)
                       + u_speed * (np.log(cfg.v_rel_max_mps) - np.log(cfg.v_rel_min_mps)))
        a = u_axis * 2.0 * np.pi
        axis = np.cos(a)[:, None] * basis[:, 0] + np.sin(a)[:, None] * basis[:, 2]
        v_t = _rotate(v_a, axis, 2.0 * np.arcsin(speed / (2.0 * vmag)))
        v_rel = v_t - v_a
        # the threat's RTN frame at TCA needs its position; at GEO the frame of the agent's
        # position with the threat's velocity differs from it by < miss / R_GEO (~1e-4 rad)
        cov_t = cov_eci(st, r_a, v_t)
        lt = np.linalg.cholesky(cov_t)
        e2 = plane_axes(v_rel, basis[:, 0], basis[:, 2])  # (N, 2, 3)
        p0 = e2 @ (cov_a[:, 0] + cov_t[:, 0]) @ np.swapaxes(e2, -1, -2)
        l0 = np.linalg.cholesky(p0)
        rad = np.sqrt(u_rad) * cfg.nominal_miss_sigma_max
        ang = u_ang * 2.0 * np.pi
        d_plane = np.einsum("nij,nj->ni", l0,
                            rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1))
        m_t0 = m_a0 + np.einsum("nij,ni->nj", e2, d_plane)
        r_t = m_t0 + np.einsum("nij,nj->ni", lt[:, 0], zt)
        mean_t = r_t[:, None] + np.einsum("nkij,nkj->nki", lt, ztk)
        mean_t[:, 0] = m_t0
        pc = pc_foster((mean_t - mean_a).reshape(-1, 3),
                       np.broadcast_to(v_rel[:, None], (N, K, 3)).reshape(-1, 3),
                       (cov_a + cov_t).reshape(-1, 3, 3), cfg.hbr_m).reshape(N, K)
        return speed, rad, r_t, v_t, mean_t, cov_t, pc

    slots = [threat(u[:, 1], u[:, 2], u[:, 3], u[:, 4], z[:, 3:6], zk[..., 3:6])]
    for j in range(extra.shape[1]):
        x = extra[:, j]
        o = _N_THREAT_DRAWS
        slots.append(threat(x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, o:o + 3],
                            x[:, o + 3:].reshape(N, K, 3)))
    speed, rad, r_t, v_t, mean_t, cov_t, pc = (np.stack(x, axis=1) for x in zip(*slots))
    active = np.arange(len(slots))[None] < count[:, None]
    pc = np.where(active[..., None], pc, 0.0)
    # 5. the threats' true trajectories over the collision window
    M = len(slots)
    nw = tl.step(tl.window_s)
    rb, vb = D.propagate(r_t.reshape(N * M, 3), v_t.reshape(N * M, 3), -tl.dt_s, nw, table,
                         EPHEMERIS_GRID_S, fm, t0_s=tl.t_tca_s)
    rw, vw = D.propagate(rb, vb, tl.dt_s, 2 * nw, table, EPHEMERIS_GRID_S, fm,
                         t0_s=tl.t_tca_s - nw * tl.dt_s, keep=True)
    rw = rw.reshape(len(rw), N, M, 3)
    vw = vw.reshape(len(vw), N, M, 3)
    return Events(index, tl, slot, count, speed, rad, r_cdm, v_cdm, r_a, v_a, r_t, v_t,
                  stm_rv, mean_a, mean_t, cov_a, cov_t, pc, rw, vw)
