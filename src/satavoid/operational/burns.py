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
from numba import njit, prange

from satavoid.operational.scenario import combined_pc
from satavoid.risk.covariance import CovarianceError
from satavoid.risk.frame import encounter_frame
from satavoid.risk.pc import DEFAULT_RTOL, OK, foster_point, pc_foster, raise_status

BISECTION_STEPS = 40  # on a bracket [l, 2 l]: relative precision 2^-40
GOLDEN_STEPS = 24  # on 2 grid cells: angle precision 4 pi / n_dir * 0.618^24
MAX_DOUBLINGS = 80
NO_EXIT = -1  # status of a ray that never left the set Pc > target


class Burn(NamedTuple):
    dv_mps: np.ndarray  # (B, 3) ECI burn at t_b (zeros where none is needed)
    needed: np.ndarray  # (B,) bool: the target was not met without a burn
    dmu_m: np.ndarray  # (B, 2) planned in-plane miss change


def _plane(r_rel, v_rel):
    e = encounter_frame(r_rel, v_rel)  # (B, 3, 3) rows x, y, z
    return e[:, :2], np.einsum("bij,bj->bi", e[:, :2], r_rel)


@njit(cache=True)
def _exit_row(mu0, u, e2, v, cov, hbr, target, scale, rtol):
    """(l, status) of one ray mu0 + l u (2,) leaving the set Pc > target: doubling from
    scale, then BISECTION_STEPS bisections, l on the feasible side; status the first
    non-OK `foster_point` status (or NO_EXIT). mu is mapped to the 3-D miss r = mu e2 (the
    in-plane axes) as `pc_foster` would see it."""
    basis = np.empty((3, 3))
    prob = np.empty(4)
    r = np.empty(3)
    status = OK

    def above(length, status):
        m0 = mu0[0] + length * u[0]
        m1 = mu0[1] + length * u[1]
        for j in range(3):
            r[j] = m0 * e2[0, j] + m1 * e2[1, j]
        p, st = foster_point(r, v, cov, hbr, rtol, False, basis, prob)
        return p > target, (st if status == OK else status)

    hi = scale
    lo = 0.0
    found = False
    for _ in range(MAX_DOUBLINGS):
        bad, status = above(hi, status)
        if not bad:
            found = True
            break
        lo = hi
        hi = 2.0 * hi
    if not found and status == OK:
        status = NO_EXIT
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        bad, status = above(mid, status)
        if bad:
            lo = mid
        else:
            hi = mid
    return hi, status


@njit(cache=True, parallel=True)
def _exit_kernel(mu0, u, e2, v, cov, hbr, target, scale, rtol, out, status):
    """`_exit_row` of every row k (rows in parallel: each is independent, so the result
    does not depend on the thread count)."""
    for k in prange(mu0.shape[0]):
        out[k], status[k] = _exit_row(mu0[k], u[k], e2[k], v[k], cov[k], hbr, target[k],
                                      scale[k], rtol)


class _PcExit:
    """Ray exit of the set Pc > target (bisection on the Pc of `pc_foster`, one numba
    kernel call per batch of rays)."""

    def __init__(self, e2, mu0, v_rel, cov, hbr, target):
        self.e2 = np.ascontiguousarray(e2, dtype=float)
        self.mu0 = np.ascontiguousarray(mu0, dtype=float)
        self.v = np.ascontiguousarray(v_rel, dtype=float)
        self.c = np.ascontiguousarray(cov, dtype=float)
        self.hbr = float(hbr)
        self.t = np.ascontiguousarray(
            np.broadcast_to(np.asarray(target, float), (len(mu0),)))  # per row
        if not (np.isfinite(self.c).all() and np.isfinite(self.mu0).all()
                and np.isfinite(self.v).all()):
            raise CovarianceError("min-norm burn: NaN or inf in the CDM's miss, relative "
                                  "velocity or combined covariance")
        s = np.linalg.eigvalsh(e2 @ cov @ np.swapaxes(e2, -1, -2))
        self.scale = np.sqrt(s[:, -1]) + hbr  # a first bracket length

    def __call__(self, rows, u):
        """l (n,) with Pc(mu0 + l u) = target (Pc <= target at the returned l)."""
        rows = np.asarray(rows)
        out = np.empty(len(rows))
        status = np.empty(len(rows), dtype=np.int64)
        _exit_kernel(self.mu0[rows], np.ascontiguousarray(u, dtype=float), self.e2[rows],
                     self.v[rows], self.c[rows], self.hbr, self.t[rows], self.scale[rows],
                     DEFAULT_RTOL, out, status)
        if (status == NO_EXIT).any():
            raise RuntimeError("min-norm burn: no feasible point found along a ray")
        raise_status(status, "min-norm burn (pc_foster)")
        return out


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
                  miss_m=None, n_dir: int = 48, u_plane=None) -> Burn:
    """Least-norm burns (B, 3) at t_b for B encounters.

    r_rel_m, v_rel_mps (B, 3): the CDM's miss vector (threat - agent) and relative velocity
    at TCA; stm_rv (B, 3, 3): d r_agent(TCA) / d v_agent(t_b). Either the Pc target (with
    cov_m2 (B, 3, 3) combined covariance, hbr_m) -- Pc after the burn <= pc_target (a
    scalar or one per row) -- or a fixed in-plane miss distance miss_m (the impulsive
    controller's). Rows already meeting the target get dv = 0 (needed False). u_plane
    (B, 2): skip the direction search and exit along these in-plane unit directions (a
    warm start, not the least burn)."""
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
        tgt = np.asarray(pc_target, float)
        tgt = float(tgt) if tgt.ndim == 0 else tgt.reshape(-1)
        exit_fn = _PcExit(e2, mu0, v, c, float(hbr_m), tgt)
        needed = pc_foster(r, v, c, float(hbr_m)) > tgt
    dmu = np.zeros((len(r), 2))
    rows = np.flatnonzero(needed)
    if len(rows) and u_plane is not None:
        u = np.asarray(u_plane, float).reshape(-1, 2)[rows]
        dmu[rows] = exit_fn(rows, u)[:, None] * u
    elif len(rows):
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


# --------------------------------------------------------------------------- several threats
FIXED_POINT_STEPS = 30  # per-threat target updates of min_norm_burn_multi
SCALE_DOUBLINGS = 60


def combined_after(r_rel_m, v_rel_mps, stm_rv, cov_m2, active, hbr_m, dv_mps):
    """Combined Pc (B,) of B events with M threats after the burns dv (B, 3) (linear
    model: every threat's miss moves by -G dv); r_rel, v_rel (B, M, 3), cov (B, M, 3, 3),
    active (B, M)."""
    b, m = active.shape
    shift = np.einsum("bij,bj->bi", stm_rv, dv_mps)
    pc = pc_foster((r_rel_m - shift[:, None]).reshape(-1, 3), v_rel_mps.reshape(-1, 3),
                   cov_m2.reshape(-1, 3, 3), float(hbr_m)).reshape(b, m)
    return combined_pc(np.where(active, pc, 0.0), axis=1)


def _scale_to(feasible, dv):
    """Smallest factor s >= 1 (doubling, then bisection) with feasible(s dv); rows (B,)
    already feasible keep s = 1. Returns s (B,) (inf where no doubling made it feasible)."""
    n = len(dv)
    ok = feasible(np.ones(n), np.arange(n))
    s = np.ones(n)
    rows = np.flatnonzero(~ok & (np.linalg.norm(dv, axis=1) > 0))
    s[np.flatnonzero(~ok & (np.linalg.norm(dv, axis=1) == 0))] = np.inf
    if not len(rows):
        return s
    lo = np.ones(len(rows))
    hi = 2.0 * lo
    good = np.zeros(len(rows), bool)
    for _ in range(SCALE_DOUBLINGS):
        good = feasible(hi, rows)
        if good.all():
            break
        lo = np.where(good, lo, hi)
        hi = np.where(good, hi, 2.0 * hi)
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        g = feasible(mid, rows)
        lo = np.where(g, lo, mid)
        hi = np.where(g, mid, hi)
    s[rows] = np.where(good, hi, np.inf)
    return s


def min_norm_burn_multi(r_rel_m, v_rel_mps, stm_rv, cov_m2, active, hbr_m, pc_target,
                        n_dir: int = 48) -> np.ndarray:
    """Burns (B, 3) at t_b bringing the combined Pc 1 - prod(1 - Pc_i) of B events with M
    threats to <= pc_target (linear model), near-least delta-v. Candidates: every active
    threat i with Pc_i > pc_target / 10 before the burn (with M <= 3 threats the one
    carrying the most risk is always one). For each, its single-threat least-norm burn
    (`min_norm_burn`) to a target tau_i (first pc_target Pc_i / combined), tau_i lowered
    (tau <- 0.999 tau pc_target / combined, along the found in-plane direction) until the
    combined Pc meets the target, the direction searched again at the final tau (kept if
    it meets the target and is smaller), then scaled along its direction if still needed;
    the least of the candidates. When one threat carries the risk this is its own
    least-norm burn to the target less the others' share; never below max_i of the
    single-threat burns to pc_target (a lower bound). Rows already meeting the target get
    0. r_rel, v_rel (B, M, 3), stm_rv (B, 3, 3), cov (B, M, 3, 3), active (B, M)."""
    r = np.asarray(r_rel_m, float)
    v = np.asarray(v_rel_mps, float)
    g = np.asarray(stm_rv, float)
    c = np.asarray(cov_m2, float)
    act = np.asarray(active, bool)
    b, m = act.shape
    t = float(pc_target)

    def comb(dv, rows):
        return combined_after(r[rows], v[rows], g[rows], c[rows], act[rows], hbr_m, dv)

    pc0 = np.where(act, pc_foster(r.reshape(-1, 3), v.reshape(-1, 3), c.reshape(-1, 3, 3),
                                  float(hbr_m)).reshape(b, m), 0.0)
    c0 = combined_pc(pc0, axis=1)
    need = c0 > t
    # candidate pairs (row, threat), all solved together
    pr, pi = np.nonzero(need[:, None] & act & (pc0 > 0.1 * t))
    best = np.zeros((b, 3))
    cost = np.where(need, np.inf, 0.0)
    if len(pr):

        def solve(tau, sub, u=None):
            rr, ii = pr[sub], pi[sub]
            o = min_norm_burn(r[rr, ii], v[rr, ii], g[rr], cov_m2=c[rr, ii], hbr_m=hbr_m,
                              pc_target=tau, n_dir=n_dir, u_plane=u)
            return o.dv_mps, o.dmu_m

        tau = t * pc0[pr, pi] / c0[pr]
        dv, dmu = solve(tau, np.arange(len(pr)))
        nrm = np.linalg.norm(dmu, axis=1, keepdims=True)
        u = np.where(nrm > 0, dmu / np.maximum(nrm, 1e-300), np.array([1.0, 0.0]))
        cb = comb(dv, pr)
        todo = np.flatnonzero(cb > t)
        for _ in range(FIXED_POINT_STEPS):
            if not len(todo):
                break
            tau[todo] *= 0.999 * t / np.maximum(cb[todo], 1e-300)
            dv[todo] = solve(tau[todo], todo, u[todo])[0]
            cb[todo] = comb(dv[todo], pr[todo])
            todo = todo[cb[todo] > t]
        # the direction searched again at the final target
        dv2 = solve(tau, np.arange(len(pr)))[0]
        keep = (comb(dv2, pr) <= t) & (np.linalg.norm(dv2, axis=1) < np.linalg.norm(dv, axis=1))
        dv[keep] = dv2[keep]

        def feasible(s, sub):
            return comb(s[:, None] * dv[sub], pr[sub]) <= t

        s = _scale_to(feasible, dv)
        cand = np.where(np.isfinite(s), s, 0.0)[:, None] * dv
        cc = np.where(np.isfinite(s), np.linalg.norm(cand, axis=1), np.inf)
        for j in np.argsort(cc, kind="stable")[::-1]:  # the least last
            if cc[j] < cost[pr[j]]:
                best[pr[j]], cost[pr[j]] = cand[j], cc[j]
    if np.isinf(cost).any():
        raise RuntimeError("min_norm_burn_multi: no burn found that meets the combined target")
    return best


def miss_burn_multi(r_rel_m, v_rel_mps, stm_rv, needed, miss_m, n_dir: int = 48):
    """Burns (B, 3) that move the in-plane miss of every `needed` threat (B, M) to at least
    miss_m (linear model): for each needed threat its own least-norm burn to miss_m
    (`min_norm_burn`), scaled along its direction until every needed threat's miss reaches
    miss_m (each disc, containing the unburnt miss, is left once along the ray: closed
    form), the least of these candidates."""
    r = np.asarray(r_rel_m, float)
    v = np.asarray(v_rel_mps, float)
    g = np.asarray(stm_rv, float)
    nd = np.asarray(needed, bool)
    b, m = nd.shape
    planes = [_plane(r[:, i], v[:, i]) for i in range(m)]  # (e2, mu0) per threat
    best = np.zeros((b, 3))
    cost = np.full(b, np.inf)
    cost[~nd.any(axis=1)] = 0.0
    for i in range(m):
        rows = np.flatnonzero(nd[:, i])
        if not len(rows):
            continue
        dv = min_norm_burn(r[rows, i], v[rows, i], g[rows], miss_m=miss_m, n_dir=n_dir).dv_mps
        s = np.ones(len(rows))
        for j in range(m):
            e2, mu0 = planes[j]
            wv = -np.einsum("bij,bjk,bk->bi", e2[rows], g[rows], dv)  # in-plane move per s
            m0 = mu0[rows]
            aa = np.sum(wv * wv, -1)
            bb = np.sum(m0 * wv, -1)
            cc = np.sum(m0 * m0, -1) - miss_m**2
            root = (-bb + np.sqrt(np.maximum(bb * bb - aa * cc, 0.0))) / np.maximum(aa, 1e-300)
            s = np.where(nd[rows, j], np.maximum(s, root), s)
        cand = s[:, None] * dv
        cn = np.linalg.norm(cand, axis=1)
        better = cn < cost[rows]
        best[rows[better]] = cand[better]
        cost[rows[better]] = cn[better]
    return best
