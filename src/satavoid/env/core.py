"""The batched physics core: B episodes stepped at once.

Front-ends (gymnasium env, SB3 VecEnv adapter, evaluator, planners) are thin wrappers over
`BatchedCore`; none of them integrates, collides or rewards on its own.

Body layout per episode: row 0 the agent, row 1 its no-thrust nominal (the slot it must keep),
rows 2.. the debris (padded to env.obs_debris; padding is masked out). One control step
holds the commanded acceleration for `control_interval_s`, integrated in `substeps` steps;
the collision check takes the closest approach of each agent-debris pair inside every
integration step (cubic Hermite from both ends), not only at the samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.config import Params
from satavoid.env.reward import COMPONENTS, compute_reward
from satavoid.scenario.blueprint import Blueprint, BlueprintError

OUTCOMES = ("running", "success", "collision", "fuel_depleted", "timeout")
RUNNING, SUCCESS, COLLISION, FUEL_DEPLETED, TIMEOUT = range(5)
AGENT, NOMINAL, FIRST_DEBRIS = 0, 1, 2
FUEL_EPS_KG = 1e-9


@dataclass
class StepResult:
    reward: np.ndarray  # (B,)
    components: dict[str, np.ndarray]  # each (B,)
    terminated: np.ndarray  # (B,) bool: collision or fuel depleted this step
    truncated: np.ndarray  # (B,) bool: reached max_steps this step
    outcome: np.ndarray  # (B,) int, OUTCOMES index (RUNNING while going on)
    was_active: np.ndarray  # (B,) bool: the episode was running before this step
    action: np.ndarray  # (B, 3) clipped action in the commanded frame
    dv_mps: np.ndarray  # (B,)
    d_min_m: np.ndarray  # (B,) closest approach to any debris during the step
    projected_miss_m: np.ndarray  # (B,) d_pm of the reward (reward.projected_miss_of)
    closing_speed_mps: np.ndarray  # (B,)
    nearest: np.ndarray  # (B,) debris index (-1 if none)


@njit(cache=True)
def _threat_geometry_kernel(rel_r, rel_v, mask, d, t_star, miss, closing):
    B, N = mask.shape
    inf = np.inf
    for b in range(B):
        for n in range(N):
            x, y, z = rel_r[b, n, 0], rel_r[b, n, 1], rel_r[b, n, 2]
            u, v, w = rel_v[b, n, 0], rel_v[b, n, 1], rel_v[b, n, 2]
            dist = np.sqrt(x * x + y * y + z * z)
            # dot products summed (0 + 2) + 1, as numpy's einsum does: the same bits
            vv = (u * u + w * w) + v * v
            rv = (x * u + z * w) + y * v
            ts = -rv / max(vv, 1e-300)
            if ts <= 0.0:  # np.maximum(ts, 0.0): -0.0 becomes +0.0 too
                ts = 0.0
            mx, my, mz = x + u * ts, y + v * ts, z + w * ts
            t_star[b, n] = ts
            closing[b, n] = -rv / max(dist, 1e-300)
            if mask[b, n]:
                d[b, n] = dist
                miss[b, n] = np.sqrt(mx * mx + my * my + mz * mz)
            else:
                d[b, n] = inf
                miss[b, n] = inf


@njit(cache=True)
def _relative_kernel(r, v, rel_r, rel_v):
    """rel[b, n] = body FIRST_DEBRIS + n minus the agent (body AGENT), positions and
    velocities (the numpy subtraction it replaced, one pass)."""
    for b in range(rel_r.shape[0]):
        for n in range(rel_r.shape[1]):
            for i in range(3):
                rel_r[b, n, i] = r[b, FIRST_DEBRIS + n, i] - r[b, AGENT, i]
                rel_v[b, n, i] = v[b, FIRST_DEBRIS + n, i] - v[b, AGENT, i]


def threat_geometry(rel_r: np.ndarray, rel_v: np.ndarray, mask: np.ndarray):
    """Linear encounter geometry per debris: distance, time to CA, projected miss, closing.

    rel_r, rel_v: debris minus agent (B, N, 3). Masked slots get inf distance / miss.
    d = |r|, t* = max(-r.v / |v|^2, 0), miss = |r + v t*|, closing = -r.v / |d|, one
    numba pass (the same arithmetic, in the same order, as the numpy expressions it
    replaced, so the same bits: tested).
    """
    B, N = mask.shape
    d, t_star, miss, closing = (np.empty((B, N)) for _ in range(4))
    _threat_geometry_kernel(np.ascontiguousarray(rel_r, dtype=float),
                            np.ascontiguousarray(rel_v, dtype=float),
                            np.ascontiguousarray(mask, dtype=np.bool_), d, t_star, miss, closing)
    return d, t_star, miss, closing


def approaching(d: np.ndarray, t_star: np.ndarray, horizon_s: float) -> np.ndarray:
    """Objects whose closest approach lies ahead within horizon_s (unmasked only)."""
    return (t_star > 0) & (t_star <= horizon_s) & np.isfinite(d)


def top_threat_miss(d, t_star, miss, horizon_s: float) -> np.ndarray:
    """Per episode, the smallest projected miss among the objects approaching within
    horizon_s (inf when nothing approaches)."""
    return np.where(approaching(d, t_star, horizon_s), miss, np.inf).min(axis=1, initial=np.inf)


class BatchedCore:
    def __init__(self, params: Params, batch_size: int, reward_set: str = "train",
                 capacity: int | None = None, track_risk: bool = False):
        if batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        if reward_set not in ("train", "eval"):
            raise ValueError(f"reward_set must be 'train' or 'eval', got {reward_set!r}")
        self.params = params
        self.B = B = int(batch_size)
        # debris rows simulated per episode; the observation pads up to env.obs_debris
        self.capacity = capacity or max(params.scenario.n_debris[1], 1)
        if self.capacity > params.env.obs_debris:
            raise BlueprintError(f"core capacity {self.capacity} exceeds env.obs_debris "
                                 f"({params.env.obs_debris})")
        self.N = N = self.capacity
        self.nb = N + FIRST_DEBRIS
        ph = params.physics
        self.ctrl_s = ph.control_interval_s
        self.dt_s = ph.integration_step_s
        self.substeps = ph.substeps
        self.method = D.METHODS[ph.integrator]
        self.fm = D.force_model_from(ph)
        self.grid_s = ph.ephemeris_grid_s
        self.ephemeris = params.ephemeris()  # 'builtin' or the kernel's absolute path
        self.duration_s = params.env.max_steps * self.ctrl_s + self.ctrl_s
        self.K = int(math.ceil(self.duration_s / self.grid_s)) + 2
        self.coef = getattr(params.reward, reward_set)
        self.reward_set = reward_set

        self.r = np.zeros((B, self.nb, 3))
        self.v = np.zeros((B, self.nb, 3))
        self.owner = np.repeat(np.arange(B, dtype=np.int64), self.nb)
        self.tables = np.zeros((B, self.K, 12))
        self.mask = np.zeros((B, N), dtype=bool)
        self.r_eff = np.ones(B)
        self.mass = np.ones(B)
        self.fuel = np.zeros(B)
        self.fuel0 = np.ones(B)
        self.dv_cum = np.zeros(B)
        self.t = np.zeros(B)
        self.steps = np.zeros(B, dtype=np.int64)
        self.outcome = np.full(B, SUCCESS, dtype=np.int64)  # nothing loaded: not running
        self.prev_action = np.zeros((B, 3))
        self.prev_closing = np.zeros(B)
        self.d_min_ep = np.full(B, np.inf)
        self.blueprints: list[Blueprint | None] = [None] * B
        self._geom = None  # truth geometry of the current state (reward, collisions)
        self._obs_geom = None  # what controllers see (= the truth with perfect knowledge)
        # env.knowledge: estimated: each debris' estimate minus truth (B, N, 6), from
        # satavoid.env.knowledge; None with perfect knowledge
        # track_risk: keep every object's covariance (satavoid.env.knowledge) for Pc, also
        # with perfect knowledge (the evaluator's risk metrics)
        self.estimated = params.env.knowledge == "estimated"
        self.track_risk = bool(track_risk) or self.estimated
        self.knowledge = None
        self.est_offset = None

    # ------------------------------------------------------------------ loading
    def load(self, slots, blueprints: list[Blueprint]) -> None:
        slots = np.atleast_1d(np.asarray(slots, dtype=np.int64))
        if len(slots) != len(blueprints):
            raise ValueError("one blueprint per slot")
        for s, bp in zip(slots, blueprints):
            if not isinstance(bp, Blueprint):
                raise BlueprintError(f"expected a Blueprint, got {type(bp).__name__}")
            bp.validate(obs_capacity=self.params.env.obs_debris)
            n = bp.n_debris
            if n > self.N:
                raise BlueprintError(f"blueprint {bp.blueprint_id} has {n} debris; this core "
                                     f"holds {self.N} (pass capacity=)")
            self.r[s, AGENT] = bp.agent_r_m
            self.v[s, AGENT] = bp.agent_v_mps
            self.r[s, NOMINAL] = bp.agent_r_m
            self.v[s, NOMINAL] = bp.agent_v_mps
            self.r[s, FIRST_DEBRIS:] = bp.agent_r_m  # padding rides with the nominal, masked
            self.v[s, FIRST_DEBRIS:] = bp.agent_v_mps
            self.r[s, FIRST_DEBRIS:FIRST_DEBRIS + n] = bp.debris_r_m
            self.v[s, FIRST_DEBRIS:FIRST_DEBRIS + n] = bp.debris_v_mps
            self.mask[s] = False
            self.mask[s, :n] = True
            self.tables[s] = ephemeris_table(bp.epoch_utc, self.duration_s, self.grid_s,
                                             self.ephemeris)
            self.r_eff[s] = bp.r_eff_m
            self.mass[s] = bp.agent_mass_kg
            self.fuel[s] = bp.agent_fuel_kg
            self.fuel0[s] = bp.agent_fuel_kg
            self.blueprints[s] = bp
        self.dv_cum[slots] = 0.0
        self.t[slots] = 0.0
        self.steps[slots] = 0
        self.outcome[slots] = RUNNING
        self.prev_action[slots] = 0.0
        self.d_min_ep[slots] = np.inf
        if self.track_risk:
            from satavoid.env.knowledge import CoreKnowledge

            if self.knowledge is None:
                self.knowledge = CoreKnowledge(self)
            self.knowledge.load(slots)
            if self.estimated:
                self.est_offset = self.knowledge.offsets(self.t)
        self._geom = self._obs_geom = None
        _, _, _, closing = self.truth_geometry()
        self.prev_closing[slots] = self._nearest_closing(closing)[slots]

    # ------------------------------------------------------------------ views
    @property
    def agent_r(self) -> np.ndarray:
        return self.r[:, AGENT]

    @property
    def agent_v(self) -> np.ndarray:
        return self.v[:, AGENT]

    @property
    def nominal_r(self) -> np.ndarray:
        return self.r[:, NOMINAL]

    @property
    def nominal_v(self) -> np.ndarray:
        return self.v[:, NOMINAL]

    @property
    def debris_r(self) -> np.ndarray:
        return self.r[:, FIRST_DEBRIS:]

    @property
    def debris_v(self) -> np.ndarray:
        return self.v[:, FIRST_DEBRIS:]

    @property
    def active(self) -> np.ndarray:
        return self.outcome == RUNNING

    @property
    def observed_debris_r(self) -> np.ndarray:
        """Debris positions as a controller knows them (estimates with env.knowledge:
        estimated, else the truth)."""
        if self.est_offset is None:
            return self.debris_r
        return self.debris_r + self.est_offset[..., :3]

    @property
    def observed_debris_v(self) -> np.ndarray:
        if self.est_offset is None:
            return self.debris_v
        return self.debris_v + self.est_offset[..., 3:]

    def true_relative(self) -> tuple[np.ndarray, np.ndarray]:
        """Debris minus agent position and velocity, (B, N, 3), the truth."""
        rel_r = np.empty((self.B, self.N, 3))
        rel_v = np.empty((self.B, self.N, 3))
        _relative_kernel(self.r, self.v, rel_r, rel_v)
        return rel_r, rel_v

    def relative(self) -> tuple[np.ndarray, np.ndarray]:
        """Debris minus agent, (B, N, 3), as a controller knows it: the truth with perfect
        knowledge, the debris' estimates with env.knowledge: estimated."""
        rel_r, rel_v = self.true_relative()
        if self.est_offset is not None:
            rel_r += self.est_offset[..., :3]
            rel_v += self.est_offset[..., 3:]
        return rel_r, rel_v

    def geometry(self):
        """(d, t_star, miss, closing) per debris as a controller sees it (threat_geometry)."""
        return self.geometry_full()[2:]

    def geometry_full(self):
        """(rel_r, rel_v, d, t_star, miss, closing) as a controller sees it, computed once per
        state (step() and load() drop the cached value); the truth with perfect knowledge."""
        if self.est_offset is None:
            return self.truth_geometry_full()
        if self._obs_geom is None:
            rel_r, rel_v = self.relative()
            self._obs_geom = (rel_r, rel_v, *threat_geometry(rel_r, rel_v, self.mask))
        return self._obs_geom

    def truth_geometry(self):
        return self.truth_geometry_full()[2:]

    def truth_geometry_full(self):
        """(rel_r, rel_v, d, t_star, miss, closing) of the truth: what the reward, the
        collision check and the metrics use, whatever the controller knows."""
        if self._geom is None:
            rel_r, rel_v = self.true_relative()
            self._geom = (rel_r, rel_v, *threat_geometry(rel_r, rel_v, self.mask))
        return self._geom

    def _nearest_closing(self, closing, d=None):
        if d is None:
            d, _, _, _ = self.truth_geometry()
        return closing[np.arange(self.B), np.argmin(d, axis=1)]

    def offset_rtn(self) -> np.ndarray:
        """Agent minus nominal, in the nominal's RTN frame (B, 3)."""
        basis = D.rtn_basis(self.nominal_r, self.nominal_v)
        return np.einsum("bij,bj->bi", basis, self.agent_r - self.nominal_r)

    def offset_m(self) -> np.ndarray:
        return D.norm3(self.agent_r - self.nominal_r)

    # ------------------------------------------------------------------ stepping
    def step(self, action) -> StepResult:
        a = D.check_actions(action, self.B)
        a = np.clip(a, -1.0, 1.0)
        active = self.active.copy()
        ph = self.params.physics
        basis = D.rtn_basis(self.agent_r, self.agent_v) if ph.thrust_frame == "rtn" else None
        acc, dv, used = D.thrust_and_fuel(a, self.mass, self.fuel, ph.max_thrust_mps2,
                                          self.ctrl_s, ph.isp_s, basis=basis)
        acc[~active] = 0.0
        dv = np.where(active, dv, 0.0)
        used = np.where(active, used, 0.0)
        acc_full = np.zeros_like(self.r)
        acc_full[:, AGENT] = acc
        acc_flat = acc_full.reshape(-1, 3)
        r_flat = self.r.reshape(-1, 3)
        v_flat = self.v.reshape(-1, 3)
        d_t = np.full(self.B, np.inf)  # closest approach to any debris during the step
        t_sub = self.t.copy()
        p1, w1 = self.true_relative()
        for _ in range(self.substeps):
            p0, w0 = p1, w1
            D.advance(r_flat, v_flat, self.owner, t_sub, acc_flat, self.dt_s, self.tables,
                      self.grid_s, self.fm, self.method)
            p1, w1 = self.true_relative()
            D.episode_min_distance(p0, w0, p1, w1, self.mask, self.dt_s, d_t)
            t_sub = np.where(active, t_sub + self.dt_s, t_sub)
        self._geom = (p1, w1, *threat_geometry(p1, w1, self.mask))  # the new state's truth
        self._obs_geom = None
        self.t = t_sub
        if self.estimated:
            self.est_offset = self.knowledge.offsets(self.t)
        self.steps = self.steps + active
        self.mass = self.mass - used
        self.fuel = np.maximum(self.fuel - used, 0.0)
        self.dv_cum = self.dv_cum + dv

        collided = active & (d_t < self.r_eff)
        d_now, t_star, miss, closing = self.truth_geometry()
        nearest = np.argmin(d_now, axis=1)
        rows = np.arange(self.B)
        has = np.isfinite(d_now[rows, nearest])
        if self.params.reward.projected_miss_of == "threat":
            d_pm = top_threat_miss(d_now, t_star, miss, self.params.env.threat_horizon_s)
        else:
            d_pm = np.where(has, miss[rows, nearest], np.inf)
        v_close = np.where(has, closing[rows, nearest], 0.0)
        da2 = np.sum((a - self.prev_action) ** 2, axis=1)
        reward, comps = compute_reward(
            self.params.reward, self.coef, collided=collided, d_t=d_t, d_coll=self.r_eff, dv=dv,
            dv_cum=self.dv_cum, d_pm=d_pm, v_close=v_close, v_close_prev=self.prev_closing,
            da2=da2, step=self.steps, active=active,
        )

        outcome = self.outcome.copy()
        depleted = active & ~collided & (self.fuel <= FUEL_EPS_KG)
        at_end = active & ~collided & ~depleted & (self.steps >= self.params.env.max_steps)
        kept = self.offset_m() <= self.params.env.station_keeping_tolerance_m
        outcome[collided] = COLLISION
        outcome[depleted] = FUEL_DEPLETED
        outcome[at_end & kept] = SUCCESS
        outcome[at_end & ~kept] = TIMEOUT
        self.outcome = outcome
        self.d_min_ep = np.where(active, np.minimum(self.d_min_ep, d_t), self.d_min_ep)
        self.prev_action = np.where(active[:, None], a, self.prev_action)
        self.prev_closing = np.where(active, v_close, self.prev_closing)
        return StepResult(
            reward=reward,
            components=comps,
            terminated=collided | depleted,
            truncated=at_end,
            outcome=outcome,
            was_active=active,
            action=a,
            dv_mps=dv,
            d_min_m=np.where(active, d_t, np.inf),
            projected_miss_m=d_pm,
            closing_speed_mps=v_close,
            nearest=np.where(has, nearest, -1),
        )


def no_action_collides(params: Params, blueprints: list[Blueprint]) -> np.ndarray:
    """Does the coasting agent collide in each blueprint (within the episode)?"""
    core = BatchedCore(params, len(blueprints), "eval",
                       capacity=max(max(bp.n_debris for bp in blueprints), 1))
    core.load(np.arange(len(blueprints)), blueprints)
    t_last = max((float(bp.threat_tca_s.max()) for bp in blueprints if bp.collision_course),
                 default=params.env.max_steps * core.ctrl_s)
    n = min(params.env.max_steps, int(math.ceil(t_last / core.ctrl_s)) + 2)
    hit = np.zeros(len(blueprints), dtype=bool)
    zero = np.zeros((len(blueprints), 3))
    for _ in range(n):
        res = core.step(zero)
        hit |= res.outcome == COLLISION
        if not core.active.any():
            break
    return hit


__all__ = ["BatchedCore", "StepResult", "OUTCOMES", "COMPONENTS", "threat_geometry",
           "approaching", "top_threat_miss",
           "no_action_collides", "RUNNING", "SUCCESS", "COLLISION", "FUEL_DEPLETED", "TIMEOUT"]
