"""The min-norm burn: the smallest delta-v at a burn time t_b that moves a CDM's predicted
miss so that its Pc reaches a target (or its in-plane miss reaches a distance).

Linear model: a burn dv at t_b moves the agent's TCA position by G dv, G = d r(TCA) /
d v(t_b) (the rv block of the agent's STM, `satavoid.risk.stm`), so the CDM's miss vector
r_rel = r_threat - r_agent becomes r_rel - G dv. In the conjunction plane (rows x, y of
`satavoid.risk.frame.encounter_frame`, kept from the unmanoeuvred encounter: a cm/s burn
tilts a >= 1 m/s relative velocity by < 1 %) the miss mu0 = E r_rel (2,) moves by A dv,
A = -E G (2, 3). For a wanted in-plane shift dmu the least-norm burn is the pseudo-inverse
dv = A^T (A A^T)^-1 dmu, of norm sqrt(dmu^T (A A^T)^-1 dmu).

The set where Pc > target is convex: Pc(mu) is the convolution of a Gaussian with the
disc's indicator, both log-concave, so Pc is log-concave in mu. Along any ray mu0 + l u
from a point inside it Pc therefore crosses the target exactly once, found by bracketing
(doubling) and bisection on l with `pc_foster`; the cost of the ray is l(u) |u|_M, M =
(A A^T)^-1. The direction is searched on a grid of `n_dir` angles, then refined by golden
section between the best grid angle's neighbours (the cost is smooth in the angle). The
returned burn lies on the feasible side (Pc <= target); tested against brute force over
3-D burn directions (tests/test_operational_burns.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from satavoid.risk.frame import encounter_frame
from satavoid.risk.pc import pc_foster

BISECTION_STEPS = 40  # on a bracket [l, 2 l]: relative precision 2^-40
GOLDEN_STEPS = 24  # on 2 grid cells: angle precision 4 pi / n_dir * 0.618^24
MAX_DOUBLINGS = 80


class Burn(NamedTuple):
    dv_mps: np.ndarray  # (B, 3) ECI burn at t_b (zeros where none is needed)
    needed: np.ndarray  # (B,) bool: the target was not met without a burn
    dmu_m: np.ndarray  # (B, 2) planned in-plane miss change


def _plane(r_rel, v_rel):
    e = encounter_frame(r_rel, v_rel)  # (B, 3, 3) rows x, y, z
    return e[:, :2], np.einsum("bij,bj->bi", e[:, :2], r_rel)


class _PcExit:
    """Ray exit of the set Pc > target (bisection on pc_foster)."""

    def __init__(self, e2, mu0, v_rel, cov, hbr, target):
        self.e2, self.mu0, self.v, self.c, self.hbr, self.t = e2, mu0, v_rel, cov, hbr, target
        s = np.linalg.eigvalsh(e2 @ cov @ np.swapaxes(e2, -1, -2))
        self.scale = np.sqrt(s[:, -1]) + hbr  # a first bracket length

    def pc(self, rows, mu):
        r = np.einsum("bi,bij->bj", mu, self.e2[rows])
        return pc_foster(r, self.v[rows], self.c[rows], self.hbr)

    def __call__(self, rows, u):
        """l (n,) with Pc(mu0 + l u) = target (Pc <= target at the returned l)."""
        mu0 = self.mu0[rows]
        hi = self.scale[rows].copy()
        lo = np.zeros_like(hi)
        for _ in range(MAX_DOUBLINGS):
            p = self.pc(rows, mu0 + hi[:, None] * u)
            bad = p > self.t
            if not bad.any():
                break
            lo = np.where(bad, hi, lo)
            hi = np.where(bad, 2.0 * hi, hi)
        else:
            raise RuntimeError("min-norm burn: no feasible point found along a ray")
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            p = self.pc(rows, mu0 + mid[:, None] * u)
            bad = p > self.t
            lo = np.where(bad, mid, lo)
            hi = np.where(bad, hi, mid)
        return hi


class _MissExit:
    """Ray exit of the disc |mu| < miss (closed form)."""

    def __init__(self, mu0, miss_m):
        self.mu0, self.d = mu0, miss_m

    def __call__(self, rows, u):
        m = self.mu0[rows]
        b = np.sum(m * u, -1)
        c = np.sum(m * m, -1) - self.d**2
        return -b + np.sqrt(np.maximum(b * b - c, 0.0))


def _search(exit_fn, rows, minv, n_dir):
    """Least-cost exit direction per row: grid, then golden section. Returns dmu (n, 2)."""
    n = len(rows)
    phi = np.arange(n_dir) * (2.0 * np.pi / n_dir)
    u = np.stack([np.cos(phi), np.sin(phi)], -1)  # (J, 2)
    rr = np.repeat(rows, n_dir)
    uu = np.tile(u, (n, 1))
    lam = exit_fn(rr, uu).reshape(n, n_dir)
    w = np.sqrt(np.einsum("ji,nik,jk->nj", u, minv, u))  # |u|_M (n, J)
    cost = lam * w
    j = np.argmin(cost, axis=1)

    def f(ang):
        uv = np.stack([np.cos(ang), np.sin(ang)], -1)
        lm = exit_fn(rows, uv)
        return lm * np.sqrt(np.einsum("ni,nik,nk->n", uv, minv, uv)), lm, uv

    h = 2.0 * np.pi / n_dir
    a = phi[j] - h
    b = phi[j] + h
    g = (np.sqrt(5.0) - 1.0) / 2.0
    x1 = b - g * (b - a)
    x2 = a + g * (b - a)
    f1 = f(x1)[0]
    f2 = f(x2)[0]
    for _ in range(GOLDEN_STEPS):
        left = f1 < f2  # the minimum lies in [a, x2]
        b = np.where(left, x2, b)
        a = np.where(left, a, x1)
        xn = np.where(left, b - g * (b - a), a + g * (b - a))
        fn = f(xn)[0]
        x2, f2, x1, f1 = (np.where(left, x1, xn), np.where(left, f1, fn),
                          np.where(left, xn, x2), np.where(left, fn, f2))
    best_c, best_l, best_u = f(0.5 * (a + b))
    grid_c = cost[np.arange(n), j]
    use_grid = grid_c < best_c  # never worse than the grid
    lam_out = np.where(use_grid, lam[np.arange(n), j], best_l)
    u_out = np.where(use_grid[:, None], u[j], best_u)
    return lam_out[:, None] * u_out


def min_norm_burn(r_rel_m, v_rel_mps, stm_rv, *, cov_m2=None, hbr_m=None, pc_target=None,
                  miss_m=None, n_dir: int = 48) -> Burn:
    """Least-norm burns (B, 3) at t_b for B encounters.

    r_rel_m, v_rel_mps (B, 3): the CDM's miss vector (threat - agent) and relative velocity
    at TCA; stm_rv (B, 3, 3): d r_agent(TCA) / d v_agent(t_b). Either the Pc target (with
    cov_m2 (B, 3, 3) combined covariance, hbr_m) -- Pc after the burn <= pc_target -- or a
    fixed in-plane miss distance miss_m (the impulsive controller's). Rows already meeting
    the target get dv = 0 (needed False)."""
    r = np.asarray(r_rel_m, float).reshape(-1, 3)
    v = np.asarray(v_rel_mps, float).reshape(-1, 3)
    g = np.asarray(stm_rv, float).reshape(-1, 3, 3)
    e2, mu0 = _plane(r, v)
    a = -e2 @ g  # (B, 2, 3)
    minv = np.linalg.inv(a @ np.swapaxes(a, -1, -2))
    if miss_m is not None:
        exit_fn = _MissExit(mu0, float(miss_m))
        needed = np.linalg.norm(mu0, axis=-1) < miss_m
    else:
        if cov_m2 is None or hbr_m is None or pc_target is None:
            raise ValueError("min_norm_burn needs cov_m2, hbr_m and pc_target (or miss_m)")
        c = np.asarray(cov_m2, float).reshape(-1, 3, 3)
        exit_fn = _PcExit(e2, mu0, v, c, float(hbr_m), float(pc_target))
        needed = pc_foster(r, v, c, float(hbr_m)) > pc_target
    dmu = np.zeros((len(r), 2))
    rows = np.flatnonzero(needed)
    if len(rows):
        dmu[rows] = _search(exit_fn, rows, minv[rows], int(n_dir))
    dv = np.einsum("bji,bj->bi", a, np.einsum("bij,bj->bi", minv, dmu))
    return Burn(dv, needed, dmu)


class RayGrid(NamedTuple):
    e2: np.ndarray  # (B, 2, 3) plane axes
    u: np.ndarray  # (J, 2) directions
    lam_m: np.ndarray  # (B, J) exit distances


def ray_exit_grid(r_rel_m, v_rel_mps, cov_m2, hbr_m, pc_target, n_dir) -> RayGrid:
    """Exit distances of the set Pc > pc_target along the grid directions (every row must
    exceed the target at mu0)."""
    r = np.asarray(r_rel_m, float).reshape(-1, 3)
    v = np.asarray(v_rel_mps, float).reshape(-1, 3)
    e2, mu0 = _plane(r, v)
    ex = _PcExit(e2, mu0, v, np.asarray(cov_m2, float).reshape(-1, 3, 3), float(hbr_m),
                 float(pc_target))
    phi = np.arange(n_dir) * (2.0 * np.pi / n_dir)
    u = np.stack([np.cos(phi), np.sin(phi)], -1)
    n = len(r)
    lam = ex(np.repeat(np.arange(n), n_dir), np.tile(u, (n, 1))).reshape(n, n_dir)
    return RayGrid(e2, u, lam)


def grid_cost_mps(grid: RayGrid, stm_rv) -> np.ndarray:
    """Least |dv| over the grid directions for the burn-time block stm_rv (B, 3, 3)."""
    a = -grid.e2 @ np.asarray(stm_rv, float)
    minv = np.linalg.inv(a @ np.swapaxes(a, -1, -2))
    w = np.sqrt(np.einsum("ji,nik,jk->nj", grid.u, minv, grid.u))
    return np.min(grid.lam_m * w, axis=1)
