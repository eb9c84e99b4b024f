"""The optimal-maneuver controller: the smallest delta-v that clears every threat.

At the first decision step (perfect knowledge, like every baseline here) it solves

    minimise |dv|  subject to  |P_j (b_j + M_j dv)| >= d_req   for every threat j,

with b_j the agent-minus-debris position at threat j's TCA on the no-thrust trajectory, P_j
the projector onto the plane normal to the relative velocity of the flown trajectory there,
w_j + N_j dv (so |P_j(.)| is the closest approach of the linearised encounter, not merely
the distance at the nominal TCA), M_j (N_j) the sensitivity of the agent's position
(velocity) at TCA_j to the planned burn, and d_req = clearance_factor * r_eff. M_j and N_j
come from `evaluation.bound.linearise`: finite differences of the simulator's own
propagator, for the burn *as executed*: the delta-v is delivered at full thrust over the
fewest control steps (the last one throttled), each held for the control interval, so
M_j = sum_m (dv_m / |dv|) M_j(step m). Schedule, M_j and the encounter plane depend on the
solution: sequential linearisation, converged in a few iterations.

Solver: one threat has an exact solution. In the encounter plane the reachable miss is
c + A dv (c = E^T b, A = E^T M, E a basis of the plane); for a target miss y on the circle
|y| = d_req the smallest burn is the minimum-norm dv = A^+ (y - c), so the optimum is a 1-D
minimisation over the angle of y (dense grid + Newton). Several threats: if the single-threat
optimum of one threat clears all the others it is the global optimum (it solves a relaxation);
otherwise SLSQP from several starts (every single-threat optimum, their sum, 14 fixed
directions), best feasible kept.

Then the plan is flown on a copy of the core (the same physics and collision check) through
the last TCA; if the simulated closest approach falls short of the target, d_req is raised
by the shortfall and the plan re-solved. Afterwards the controller coasts; with
`controllers.optimal.replan` it re-plans when an object comes onto a collision course.
Derivation and measurements: docs/optimal.md.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from satavoid.astro import dynamics as D
from satavoid.config import Params
from satavoid.controllers.base import Controller
from satavoid.env.core import RUNNING, SUCCESS
from satavoid.evaluation.bound import linearise

# fixed, symmetry-breaking SLSQP starts (several threats): the 6 axes and 8 cube diagonals,
# slightly rotated so that no start sits on a symmetry plane of a hand-built case
_ROT = np.array([[0.96, -0.2, 0.19], [0.22, 0.97, -0.1], [-0.16, 0.14, 0.98]])
_START_DIRECTIONS = [
    _ROT @ (v / np.linalg.norm(v)) for v in
    [np.eye(3)[i] * sg for i in range(3) for sg in (1.0, -1.0)]
    + [np.array([x, y, z]) for x in (1.0, -1.0) for y in (1.0, -1.0) for z in (1.0, -1.0)]
]
ANGLES = 720
NEWTON = 8
MAX_SCHEDULE_ITERS = 12


# ----------------------------------------------------------------------------- solver
def _plane_basis(w: np.ndarray) -> np.ndarray:
    """(..., 3, 2): orthonormal basis of the plane normal to w."""
    w = np.asarray(w, float)
    wn = np.linalg.norm(w, axis=-1, keepdims=True)
    wh = w / np.maximum(wn, 1e-300)
    ref = np.where(np.abs(wh[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]),
                   np.array([0.0, 1.0, 0.0]))
    e1 = np.cross(wh, ref)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(wh, e1)
    return np.stack([e1, e2], axis=-1)


def single_threat_min_dv(b: np.ndarray, w: np.ndarray, M: np.ndarray, d_req) -> np.ndarray:
    """Exact minimum-norm dv with |P (b + M dv)| >= d_req, batched: b, w (S, 3), M (S, 3, 3).

    Zero when the nominal closest approach already clears d_req.
    """
    b = np.asarray(b, float).reshape(-1, 3)
    S = len(b)
    w = np.asarray(w, float).reshape(S, 3)
    M = np.asarray(M, float).reshape(S, 3, 3)
    d = np.broadcast_to(np.asarray(d_req, float), (S,))
    E = _plane_basis(w)  # (S, 3, 2)
    c = np.einsum("sik,si->sk", E, b)  # (S, 2)
    A = np.einsum("sik,sij->skj", E, M)  # (S, 2, 3)
    G = np.linalg.pinv(A)  # (S, 3, 2)
    Q = np.einsum("sik,sil->skl", G, G)  # (S, 2, 2)
    th = np.linspace(0.0, 2 * math.pi, ANGLES, endpoint=False)
    y = np.stack([np.cos(th), np.sin(th)], axis=-1)  # (T, 2)
    z = d[:, None, None] * y[None] - c[:, None]  # (S, T, 2)
    f = np.einsum("stk,skl,stl->st", z, Q, z)
    t = th[np.argmin(f, axis=1)]
    for _ in range(NEWTON):  # Newton on f'(theta) = 0 from the best grid angle
        cs, sn = np.cos(t), np.sin(t)
        yv = np.stack([cs, sn], -1)
        y1 = np.stack([-sn, cs], -1)
        zz = d[:, None] * yv - c
        Qz = np.einsum("skl,sl->sk", Q, zz)
        Qy1 = np.einsum("skl,sl->sk", Q, y1)
        g = 2 * d * np.sum(y1 * Qz, -1)
        hss = 2 * d * (np.sum(-yv * Qz, -1) + d * np.sum(y1 * Qy1, -1))
        step = np.where(hss > 0, g / np.where(hss > 0, hss, 1.0), 0.0)
        t = t - np.clip(step, -0.05, 0.05)
    yv = np.stack([np.cos(t), np.sin(t)], -1)
    dv = np.einsum("skl,sl->sk", G, d[:, None] * yv - c)
    clear = np.linalg.norm(c, axis=-1) >= d
    dv[clear] = 0.0
    return dv


def _miss(b, w, M, dv):
    """Linearised closest approach of each threat, (k,)."""
    x = b + np.einsum("kij,j->ki", M, dv)
    wh = w / np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-300)
    return np.linalg.norm(x - wh * np.sum(x * wh, -1, keepdims=True), axis=-1)


def min_dv(b: np.ndarray, w: np.ndarray, M: np.ndarray, d_req: float,
           x0: np.ndarray | None = None) -> np.ndarray:
    """Minimum-norm dv with |P_j (b_j + M_j dv)| >= d_req for every threat j (k >= 1).

    x0: the solution of a nearby problem (re-solving after a small change of M or d_req):
    a local refinement from it (plus the single-threat starts) replaces the global search.
    """
    b, w, M = (np.asarray(x, float) for x in (b, w, M))
    k = len(b)
    if k == 0:
        return np.zeros(3)
    singles = single_threat_min_dv(b, w, M, np.full(k, d_req))
    tol = 1e-9 * d_req
    norms = np.linalg.norm(singles, axis=1)
    # the largest single-threat optimum solves a relaxation: if it clears every threat it
    # is the optimum of the whole problem
    order = np.argsort(-norms)
    if np.all(_miss(b, w, M, singles[order[0]]) >= d_req - tol):
        return singles[order[0]]
    from scipy.optimize import minimize

    wh = w / np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-300)
    P = np.eye(3) - wh[:, :, None] * wh[:, None, :]
    Pb = np.einsum("kij,kj->ki", P, b) / d_req  # scaled by d_req: constraints of order one
    PM = np.einsum("kij,kjl->kil", P, M) / d_req

    def con(x):
        y = Pb + PM @ x
        return np.sum(y * y, -1) - 1.0

    def con_jac(x):
        y = Pb + PM @ x
        return 2.0 * np.einsum("ki,kij->kj", y, PM)

    cons = [{"type": "ineq", "fun": con, "jac": con_jac}]
    starts = [singles[j] for j in order] + [singles.sum(axis=0)]
    if x0 is not None and np.linalg.norm(x0) > 0:
        starts.insert(0, np.asarray(x0, float))
    else:
        scale = max(norms[order[0]], 1e-6)
        starts += [scale * u for u in _START_DIRECTIONS]
    best, best_n = None, np.inf
    for xs in starts:
        res = minimize(lambda x: float(x @ x), xs, jac=lambda x: 2 * x, constraints=cons,
                       method="SLSQP", options={"maxiter": 200, "ftol": 1e-14})
        x = res.x
        n = float(np.linalg.norm(x))
        if n < best_n and np.all(_miss(b, w, M, x) >= d_req - 1e3 * tol):
            best, best_n = x, n
    if best is None:  # fall back: scale the largest candidate up until it clears everything
        x = singles[order[0]] if norms[order[0]] > 0 else singles.sum(axis=0)
        u = x / max(np.linalg.norm(x), 1e-300)
        s = max(np.linalg.norm(x), 1e-3)
        for _ in range(200):
            if np.all(_miss(b, w, M, u * s) >= d_req):
                break
            s *= 1.1
        best = u * s
    return best


def burn_schedule(dv: np.ndarray, cap_axis_mps: float, box: bool = True
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(unit direction (3,), per-step delta-v (k,)): full steps at max thrust, last partial.

    The env clips each action component to [-1, 1] in the commanded frame. With ECI commands
    (box=True) a step along u delivers at most cap_axis / max|u_i|. With RTN commands the box
    turns with the orbit during a burn, so the frame-free ball |a| <= cap_axis is used
    (box=False): never clipped, in any frame.
    """
    n = float(np.linalg.norm(dv))
    if n <= 0.0:
        return np.zeros(3), np.zeros(0)
    u = dv / n
    cap = cap_axis_mps / float(np.max(np.abs(u))) if box else cap_axis_mps
    k = max(int(math.ceil(n / cap - 1e-12)), 1)
    steps = np.full(k, cap)
    steps[-1] = n - cap * (k - 1)
    return u, steps


# ----------------------------------------------------------------------------- controller
class OptimalController(Controller):
    name = "optimal"

    def __init__(self, params: Params):
        self.params = params
        self.cfg = params.controllers.optimal
        self.cap = params.physics.max_thrust_mps2 * params.physics.control_interval_s
        self.box = params.physics.thrust_frame == "eci"
        self.B = 0
        self.last_plan: dict[int, dict] = {}

    # ------------------------------------------------------------------ state
    def _alloc(self, B: int) -> None:
        self.B = B
        self.u = np.zeros((B, 3))
        self.sched: list[np.ndarray] = [np.zeros(0) for _ in range(B)]
        self.start = np.zeros(B, dtype=np.int64)
        self.handled: list[set[int]] = [set() for _ in range(B)]

    def reset(self, core, slots: np.ndarray) -> None:
        if self.B != core.B:
            self._alloc(core.B)
        slots = np.atleast_1d(np.asarray(slots, dtype=np.int64))
        horizon = self.params.env.max_steps * core.ctrl_s  # later TCAs cannot collide
        rows = []
        for s in slots:
            self.u[s] = 0.0
            self.sched[s] = np.zeros(0)
            self.start[s] = core.steps[s]
            bp = core.blueprints[s]
            self.handled[s] = set(int(j) for j in bp.threat_index)
            for j, t in zip(bp.threat_index, bp.threat_tca_s):
                if core.t[s] < t <= horizon:
                    rows.append((int(s), int(j), float(t)))
        self._plan(core, rows)

    def act(self, core) -> np.ndarray:
        if self.B != core.B:
            raise RuntimeError("reset(core, slots) must be called before act(core)")
        if self.cfg.replan:
            self._screen(core)
        acc = np.zeros((core.B, 3))
        for s in np.nonzero(core.active)[0]:
            m = int(core.steps[s] - self.start[s])
            if 0 <= m < len(self.sched[s]):
                acc[s] = self.u[s] * (self.sched[s][m] / core.ctrl_s)
        a = acc / self.params.physics.max_thrust_mps2
        if self.params.physics.thrust_frame == "rtn":
            basis = D.rtn_basis(core.agent_r, core.agent_v)
            a = np.einsum("bij,bj->bi", basis, a)
        return np.clip(a, -1.0, 1.0)

    # ------------------------------------------------------------------ planning
    def _linearise(self, core, rows, k_max: int):
        s = np.array([r[0] for r in rows], np.int64)
        j = np.array([r[1] for r in rows], np.int64)
        tca = np.array([r[2] for r in rows])
        return linearise(self.params, core.agent_r[s], core.agent_v[s], core.debris_r[s, j],
                         core.debris_v[s, j], core.t[s], tca, core.tables[s],
                         impulse_steps=(), held_steps=tuple(range(k_max)))

    def _solve(self, lin, rows, d_req: dict[int, float], k_avail: dict[int, int],
               warm: dict[int, np.ndarray]):
        """Per slot: (direction, schedule), with M for the schedule as flown (fixed point).

        A slot whose plan needs more burn steps than remain before its last TCA gets a
        best-effort plan: full thrust along the planned direction over every step left.
        """
        slot_of = np.array([r[0] for r in rows], np.int64)
        P = lin.M.shape[1]
        plans = {}
        for s in np.unique(slot_of):
            idx = np.nonzero(slot_of == s)[0]
            b, w, Ms, Ns = lin.b[idx], lin.w[idx], lin.M[idx], lin.N[idx]  # (k, P, 3, 3)
            weights = np.zeros(P)
            weights[0] = 1.0
            u, sched, saturated = np.zeros(3), np.zeros(0), False
            dv = warm.get(int(s))
            for _ in range(MAX_SCHEDULE_ITERS):
                Meff = np.einsum("p,kpij->kij", weights, Ms)
                # the encounter plane of the flown trajectory: relative velocity w + N dv
                w_eff = w if dv is None else w + np.einsum("p,kpij,j->ki", weights, Ns, dv)
                prev = dv
                dv = min_dv(b, w_eff, Meff, d_req[int(s)], x0=dv)
                u, sched = burn_schedule(dv, self.cap, self.box)
                saturated = len(sched) > k_avail[int(s)]
                if saturated:
                    full = (self.cap / max(float(np.max(np.abs(u))), 1e-300) if self.box
                            else self.cap)
                    sched = np.full(k_avail[int(s)], full)
                if len(sched) > P:
                    break  # more steps than linearised: the caller widens and retries
                new = np.zeros(P)
                new[:len(sched)] = sched / max(sched.sum(), 1e-300)
                same_dv = prev is not None and np.linalg.norm(dv - prev) <= 1e-9 * max(
                    np.linalg.norm(dv), 1e-12)
                if len(sched) == 0 or (same_dv and np.allclose(new, weights, rtol=0,
                                                               atol=1e-12)):
                    break
                weights = new
            plans[int(s)] = (u, sched, saturated)
            warm[int(s)] = dv
        return plans

    def _plan(self, core, rows) -> None:
        if not rows:
            return
        slots = sorted({r[0] for r in rows})
        target = {s: self.cfg.clearance_factor * float(core.r_eff[s]) for s in slots}
        accept = {s: 0.5 * (float(core.r_eff[s]) + target[s]) for s in slots}
        d_req = dict(target)
        k_avail = {s: max(1, int(math.ceil((max(r[2] for r in rows if r[0] == s)
                                             - float(core.t[s])) / core.ctrl_s - 1e-9)))
                   for s in slots}
        k_max = 1
        lin = self._linearise(core, rows, k_max)
        plans: dict[int, tuple] = {}
        warm: dict[int, np.ndarray] = {}
        corrections = dict.fromkeys(slots, 0)
        d_flown = dict.fromkeys(slots, np.inf)
        todo = list(slots)
        for _ in range(self.cfg.max_iterations):
            sub = [r for r in rows if r[0] in todo]
            for _widen in range(8):
                new = self._solve(self._subset(lin, rows, sub), sub, d_req, k_avail, warm)
                need = max(len(p[1]) for p in new.values())
                if need <= k_max:
                    break
                k_max = need
                lin = self._linearise(core, rows, k_max)
            plans.update(new)
            d_sim = self._rollout(core, rows, {s: plans[s] for s in todo})
            again = []
            for s in todo:
                d_flown[s] = d_sim[s]
                if d_sim[s] < accept[s] and not plans[s][2]:
                    d_req[s] += target[s] - d_sim[s]  # raise the target by the shortfall
                    corrections[s] += 1
                    again.append(s)
            if not again:
                break
            todo = again
        for s in slots:
            u, sched, saturated = plans[s]
            self.u[s], self.sched[s], self.start[s] = u, sched, core.steps[s]
            self.last_plan[s] = {"dv_mps": float(sched.sum()), "steps": len(sched),
                                 "d_req_m": d_req[s], "saturated": saturated,
                                 "corrections": corrections[s], "d_sim_m": d_flown[s]}

    @staticmethod
    def _subset(lin, rows, sub):
        want = set(sub)
        keep = np.array([r in want for r in rows])
        return type(lin)(b=lin.b[keep], w=lin.w[keep], M=lin.M[keep], N=lin.N[keep])

    def _rollout(self, core, rows, plans) -> dict[int, float]:
        """Fly the plans on a copy of the core; closest approach to each slot's threats."""
        sim = copy.deepcopy(core)
        slots = np.array(sorted(plans), np.int64)
        threat = np.zeros_like(sim.mask)
        for s, j, _ in rows:
            threat[s, j] = True
        sim.mask &= threat
        others = np.ones(sim.B, bool)
        others[slots] = False
        sim.outcome[others & (sim.outcome == RUNNING)] = SUCCESS  # not flown: coast, ignored
        sim.d_min_ep[slots] = np.inf
        t_end = max(r[2] for r in rows if r[0] in plans)
        n = int(math.ceil((t_end - float(core.t[slots].min())) / core.ctrl_s)) + 2
        steps0 = core.steps.copy()
        for _ in range(n):
            if not sim.active.any():
                break
            acc = np.zeros((sim.B, 3))
            for s in slots:
                u, sched = plans[int(s)][:2]
                m = int(sim.steps[s] - steps0[s])
                if m < len(sched):
                    acc[s] = u * (sched[m] / sim.ctrl_s)
            a = acc / self.params.physics.max_thrust_mps2
            if self.params.physics.thrust_frame == "rtn":
                a = np.einsum("bij,bj->bi", D.rtn_basis(sim.agent_r, sim.agent_v), a)
            sim.step(np.clip(a, -1.0, 1.0))
        return {int(s): float(sim.d_min_ep[s]) for s in slots}

    # ------------------------------------------------------------------ re-planning
    def _screen(self, core) -> None:
        """Re-plan for objects newly on a collision course (linear screen, then propagate)."""
        _, t_star, miss, _ = core.truth_geometry()  # the oracle knows the truth
        done = np.array([core.steps[s] - self.start[s] >= len(self.sched[s])
                         for s in range(core.B)])
        hit = (core.mask & (miss < core.r_eff[:, None]) & (t_star > 2 * core.ctrl_s)
               & (t_star < self.cfg.replan_horizon_s) & (core.active & done)[:, None])
        rows = []
        for s in np.nonzero(hit.any(axis=1))[0]:
            new = [int(j) for j in np.nonzero(hit[s])[0] if int(j) not in self.handled[s]]
            if not new:
                continue
            self.handled[s].update(new)
            t_now = float(core.t[s])
            bp = core.blueprints[s]
            for j, t in zip(bp.threat_index, bp.threat_tca_s):
                if t > t_now + core.ctrl_s:
                    rows.append((int(s), int(j), float(t)))
            for j in new:
                rows.append((int(s), j, t_now + float(t_star[s, j])))
        self._plan(core, rows)


__all__ = ["OptimalController", "min_dv", "single_threat_min_dv", "burn_schedule"]
