"""A small synthetic, contract-conforming set of report inputs.

`write_synthetic_inputs(root)` writes, under `root`, everything the report stage reads
(docs/contracts.md): reports/metrics.json, data/eval/episodes.parquet, the hive-partitioned
data/telemetry/ dataset and models/<algo>/progress.csv + validation.csv. It is used by the
tests and to look at the figures before the real evaluator exists.

The physics is a deliberately simple stand-in (not the simulator): the agent's nominal slot
is a circular GEO orbit, thrust displaces the agent from it by straight double integration,
and the threat debris moves in a straight line relative to the nominal slot through a chosen
miss vector at the chosen time of closest approach. The controllers are caricatures of the
real ones, tuned so that the outcomes look like the paper's (PPO avoids with a lot of
delta-v, the baselines often collide, no-action always does, the min-delta-v planner
avoids with little). Rewards follow the paper's Algorithm 2 with the eval coefficients, so
the magnitudes are realistic. Everything is seeded: same arguments, same files.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from satavoid.config import Params
from satavoid.evaluation.metrics import wilson_interval

MU_EARTH = 3.986004418e14  # m^3/s^2
R_GEO = 42_164_170.0  # m
G0 = 9.80665  # m/s^2

DEFAULT_CONTROLLERS = ("ppo", "rule_based", "impulsive", "no_action", "optimal")
COMPONENTS = ("survival", "distance", "closing", "milestone", "delta_v_penalty",
              "cumulative_penalty", "projected_miss", "collision")


@dataclass(frozen=True)
class SyntheticPaths:
    root: Path
    metrics: Path
    episodes: Path
    telemetry: Path
    models: Path


def _unit(x: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return x / n if n > 0 else x


@dataclass
class _Blueprint:
    episode: int
    seed: int
    theta0: float
    incl: float
    t_tca: float
    w: np.ndarray  # debris velocity relative to the nominal slot (ECI), m/s
    miss: np.ndarray  # debris offset from the slot at TCA, m
    dv_bound: float

    def nominal(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        n = math.sqrt(MU_EARTH / R_GEO**3)
        th = self.theta0 + n * t
        ci, si = math.cos(self.incl), math.sin(self.incl)
        r = np.array([R_GEO * math.cos(th), R_GEO * math.sin(th) * ci, R_GEO * math.sin(th) * si])
        vs = R_GEO * n
        v = np.array([-vs * math.sin(th), vs * math.cos(th) * ci, vs * math.cos(th) * si])
        return r, v

    def debris_rel(self, t: float) -> np.ndarray:
        return self.miss + self.w * (t - self.t_tca)


def _blueprints(n: int, seed: int, dt: float, max_steps: int, r_eff: float) -> list[_Blueprint]:
    out = []
    for ep in range(n):
        rng = np.random.default_rng([seed, ep])
        ttc = int(rng.integers(18, 23))
        ttc = max(3, min(ttc, max_steps // 2))
        t_tca = (ttc - 0.5 + rng.uniform(-0.3, 0.3)) * dt
        speed = float(np.exp(rng.uniform(np.log(100.0), np.log(1500.0))))
        w = _unit(rng.normal(size=3)) * speed
        perp = _unit(np.cross(w, rng.normal(size=3)))
        miss_m = rng.uniform(0.0, 0.5) * r_eff
        out.append(_Blueprint(
            episode=ep, seed=int(rng.integers(0, 2**31 - 1)), theta0=rng.uniform(0, 2 * np.pi),
            incl=np.deg2rad(rng.uniform(0.0, 0.1)), t_tca=t_tca, w=w, miss=perp * miss_m,
            dv_bound=(r_eff - miss_m) / t_tca,
        ))
    return out


def _projected(p: np.ndarray, wr: np.ndarray) -> tuple[float, np.ndarray]:
    """Time to closest approach (>= 0) and the relative position there."""
    w2 = float(wr @ wr)
    tstar = max(0.0, -float(p @ wr) / w2) if w2 > 0 else 0.0
    return tstar, p + wr * tstar


def _away(p: np.ndarray, wr: np.ndarray, r_hat: np.ndarray) -> np.ndarray:
    """Unit direction that moves the agent away from the debris' projected closest approach."""
    _, pca = _projected(p, wr)
    if np.linalg.norm(pca) > 1e-3:
        return -_unit(pca)
    return _unit(np.cross(wr, r_hat))


class _Policy:
    def __init__(self, key: str, rng: np.random.Generator, params: Params, dt: float,
                 ttc_step: int):
        self.key, self.rng, self.params, self.dt = key, rng, params, dt
        r_eff = params.scenario.r_eff_m
        d_safe = r_eff + params.reward.safety_buffer_m
        self.a_max = params.physics.max_thrust_mps2
        self.r_eff, self.d_safe = r_eff, d_safe
        self.late = rng.random() < (0.06 if key == "ppo" else 0.0)
        self.start_step = ttc_step - 1 if self.late else 1
        self.target = rng.uniform(1.2, 2.5) * d_safe
        self.react_tau = rng.uniform(40.0, 400.0)
        self._ov = np.zeros(3)
        self.rb_lateral = rng.uniform(0.0, 0.04)
        self.imp_noise = rng.uniform(0.1, 1.6)
        self.imp_hold: int | None = None
        self.imp_dir = np.zeros(3)
        self.imp_acc = 0.0
        self.opt_done = False
        lazy = rng.random() < 0.6
        self.dqn_p = 0.015 if lazy else 0.5
        self.dqn_axis = (int(rng.integers(0, 3)), float(rng.choice([-1.0, 1.0]))) if (
            not lazy and rng.random() < 0.6) else None

    def act(self, k: int, p: np.ndarray, wr: np.ndarray, r_hat: np.ndarray) -> np.ndarray:
        rng, key = self.rng, self.key
        tstar, pca = _projected(p, wr)
        miss = float(np.linalg.norm(pca))
        u = _away(p, wr, r_hat)
        if key == "no_action":
            return np.zeros(3)
        if key == "ppo":
            if k < self.start_step:
                return np.zeros(3)
            if miss < self.target and tstar > 0:
                return u * rng.uniform(0.8, 1.0)
            noise = rng.normal(scale=0.12, size=3)  # the paper's PPO keeps burning
            if tstar <= 0:  # threat passed: null the drift away from the slot
                return noise - self._ov / (self.a_max * self.dt)
            return noise
        if key == "dqn":
            # discrete {0, +-a0 e_i}: mostly idle in 60% of episodes (late, often too late),
            # a persistent one-axis drift in some (the paper's "wide orbits")
            if rng.random() < self.dqn_p:
                a = np.zeros(3)
                if self.dqn_axis is not None:
                    a[self.dqn_axis[0]] = self.dqn_axis[1]
                else:
                    a[rng.integers(0, 3)] = rng.choice([-1.0, 1.0])
                return a
            return np.zeros(3)
        if key == "rule_based":
            cfg = self.params.controllers.rule_based
            d = float(np.linalg.norm(p))
            if tstar <= 0 or tstar > self.react_tau:
                return np.zeros(3)
            rho = 1 / (1 + math.exp(-(cfg.alpha_d * self.r_eff / max(d, 1.0)
                                      + cfg.alpha_tau * (cfg.tau_crit_s - tstar) / cfg.tau_crit_s)))
            # the paper's T = T_max rho (u + beta v_rel) pushes along the line of approach,
            # which barely helps; a random lateral share lets some episodes escape
            t = rho * (-_unit(p) + cfg.beta * _unit(wr) + self.rb_lateral * u)
            return np.clip(t, -1, 1)
        if key == "impulsive":
            if self.imp_hold is None:
                cfg = self.params.controllers.impulsive
                t = min(max(tstar, cfg.min_time_s), cfg.horizon_s)
                d_req = cfg.clearance_factor * self.r_eff * self.imp_noise - miss
                self.imp_acc = min(max(2 * d_req / t**2, 0.0) / self.a_max, 1.0)
                self.imp_dir = u
                self.imp_hold = math.ceil(t / self.dt)
            if k <= self.imp_hold:
                return self.imp_dir * self.imp_acc
            return np.zeros(3)
        if key == "optimal":
            if self.opt_done or tstar <= 0:
                return np.zeros(3)
            self.opt_done = True
            cf = self.params.controllers.optimal.clearance_factor
            d_req = max(cf * self.r_eff - miss, 0.0)
            acc = d_req / (self.dt * max(tstar - self.dt / 2, self.dt / 2))
            return u * min(acc / self.a_max, 1.0)
        raise ValueError(f"unknown controller {key!r}")


def _rewards(params: Params, d: float, pm: float, vc_prev: float, vc: float, dv: float,
             dv_cum: float, da2: float, k: int, collided: bool) -> dict[str, float]:
    rp, rc = params.reward, params.reward.eval
    r_eff = params.scenario.r_eff_m
    d_safe = r_eff + rp.safety_buffer_m
    out = dict.fromkeys(COMPONENTS, 0.0)
    if collided:
        out["collision"] = -rc.collision_penalty
        return out
    out["survival"] = rc.survival
    if d > d_safe:
        out["distance"] = rc.distance * min(d - d_safe, rp.distance_cap_m)
        if dv < rp.coast_threshold_mps:
            out["distance"] += rc.coast_bonus
    else:
        out["distance"] = -rp.proximity_penalty * min(d_safe - d, rp.distance_cap_m)
    out["projected_miss"] = rc.projected_miss * min(max(pm - r_eff, 0.0), rp.projected_cap_m)
    out["closing"] = rp.closing_weight * max(0.0, (vc_prev - vc) / max(vc_prev, 1e-6))
    pen = (rc.dv_linear * dv + rc.dv_quadratic * dv * dv) * (rp.near_dv_scale if d <= d_safe
                                                              else 1.0)
    if dv > rp.large_burn_threshold_mps:
        pen += rc.large_burn * (dv - rp.large_burn_threshold_mps) ** 2
    if dv < rp.smooth_threshold_mps:
        pen += rc.smoothness * da2
    out["delta_v_penalty"] = -pen
    excess = dv_cum - rp.soft_dv_budget_mps
    if excess > 0:
        out["cumulative_penalty"] = -rc.cumulative * excess**rp.cumulative_exponent
    if k % rp.milestone_every == 0:
        out["milestone"] = rc.milestone
    return out


def _simulate(key: str, bp: _Blueprint, params: Params, max_steps: int, dt: float,
              timeout_offset_m: float) -> tuple[dict, pd.DataFrame]:
    rng = np.random.default_rng([bp.seed, sum(map(ord, key))])
    ttc_step = max(1, int(bp.t_tca // dt))
    pol = _Policy(key, rng, params, dt, ttc_step)
    a_max = params.physics.max_thrust_mps2
    isp = params.physics.isp_s
    r_eff = params.scenario.r_eff_m
    mass = params.scenario.agent_mass_kg
    fuel0 = params.scenario.agent_fuel_kg
    if key == "ppo" and rng.random() < 0.05:
        fuel0 = 2.0  # a nearly empty tank: the paper's PPO runs dry in 0.5% of episodes
    fuel = fuel0
    o = np.zeros(3)
    ov = np.zeros(3)
    dv_cum = 0.0
    d_run = math.inf
    prev_a = np.zeros(3)
    r0, v0 = bp.nominal(0.0)
    p0 = bp.debris_rel(0.0)
    vc_prev = max(-float(p0 @ bp.w) / max(np.linalg.norm(p0), 1e-9), 0.0)
    rows = []
    totals = dict.fromkeys(COMPONENTS, 0.0)
    outcome, collision_step = "success", -1
    for k in range(1, max_steps + 1):
        t0, t1 = (k - 1) * dt, k * dt
        rn0, _ = bp.nominal(t0)
        p = bp.debris_rel(t0) - o
        wr = bp.w - ov
        pol._ov = ov
        action = np.clip(pol.act(k, p, wr, _unit(rn0)), -1.0, 1.0)
        if fuel <= 0:
            action = np.zeros(3)
        a = action * a_max
        dv = float(np.linalg.norm(a)) * dt
        dm = min(mass * (1 - math.exp(-dv / (isp * G0))), fuel)
        fuel -= dm
        mass -= dm
        dv_cum += dv
        # closest approach inside the step, sampled finer than r_eff / 4 of relative travel
        n_tau = int(min(4000, max(41, math.ceil(np.linalg.norm(wr) * dt / (r_eff / 4)))))
        taus = np.linspace(0.0, dt, n_tau)
        rel = p[None, :] + wr[None, :] * taus[:, None] - 0.5 * a[None, :] * taus[:, None] ** 2
        d_step = float(np.min(np.linalg.norm(rel, axis=1)))
        o = o + ov * dt + 0.5 * a * dt * dt
        ov = ov + a * dt
        d_run = min(d_run, d_step)
        rn1, vn1 = bp.nominal(t1)
        p1 = bp.debris_rel(t1) - o
        wr1 = bp.w - ov
        d1 = float(np.linalg.norm(p1))
        _, pca = _projected(p1, wr1)
        pm = float(np.linalg.norm(pca))
        vc = -float(p1 @ wr1) / max(d1, 1e-9)
        collided = d_step < r_eff
        comp = _rewards(params, d1, pm, vc_prev, max(vc, 0.0), dv, dv_cum,
                        float(np.sum((action - prev_a) ** 2)), k, collided)
        vc_prev = max(vc, 0.0)
        prev_a = action
        for c in COMPONENTS:
            totals[c] += comp[c]
        r_hat = _unit(rn1)
        n_hat = _unit(np.cross(rn1, vn1))
        t_hat = np.cross(n_hat, r_hat)
        r_agent = rn1 + o
        debris = rn1 + bp.debris_rel(t1)
        rows.append({
            "episode": bp.episode, "blueprint_id": f"eval-{bp.episode:05d}", "step": k,
            "t_s": t1, "r_x_m": r_agent[0], "r_y_m": r_agent[1], "r_z_m": r_agent[2],
            "v_x_mps": vn1[0] + ov[0], "v_y_mps": vn1[1] + ov[1], "v_z_mps": vn1[2] + ov[2],
            "action_x": action[0], "action_y": action[1], "action_z": action[2],
            "dv_step_mps": dv, "dv_cum_mps": dv_cum, "fuel_kg": fuel,
            "d_min_m": d_step, "d_min_episode_m": d_run, "projected_miss_m": pm,
            "closing_speed_mps": vc, "nearest_debris": 0,
            "debris_x_m": debris[0], "debris_y_m": debris[1], "debris_z_m": debris[2],
            "offset_r_m": float(o @ r_hat), "offset_t_m": float(o @ t_hat),
            "offset_n_m": float(o @ n_hat),
            "reward": sum(comp.values()), **{f"r_{c}": comp[c] for c in COMPONENTS},
        })
        if collided:
            outcome, collision_step = "collision", k
            break
        if fuel <= 0:
            outcome = "fuel_depleted"
            break
        if k == max_steps and float(np.linalg.norm(o)) > timeout_offset_m:
            outcome = "timeout"
    steps = len(rows)
    episode = {
        "controller": key, "episode": bp.episode, "blueprint_id": f"eval-{bp.episode:05d}",
        "seed": bp.seed, "outcome": outcome, "success": outcome != "collision",
        "steps": steps, "reward": sum(totals.values()),
        **{f"r_{c}": totals[c] for c in COMPONENTS},
        "delta_v_mps": dv_cum, "min_distance_m": d_run, "fuel_used_kg": fuel0 - fuel,
        "collision_step": collision_step, "dv_bound_mps": bp.dv_bound,
    }
    return episode, pd.DataFrame(rows)


def metrics_from_episodes(episodes: pd.DataFrame) -> dict:
    """reports/metrics.json content (docs/contracts.md) computed from episodes.parquet rows."""
    out: dict = {}
    for key, g in episodes.groupby("controller", sort=False):
        n = len(g)
        k = int(g["success"].sum())
        succ = g[g["success"]]
        pos = succ[succ["delta_v_mps"] > 0]
        eff = float((pos["dv_bound_mps"] / pos["delta_v_mps"]).mean()) if len(pos) else None
        out[str(key)] = {
            "episodes": n,
            "success_rate": k / n,
            "success_rate_ci95": list(wilson_interval(k, n)),
            "collision_rate": (n - k) / n,
            "collisions": n - k,
            "terminations": {o: int((g["outcome"] == o).sum())
                             for o in ("success", "collision", "fuel_depleted", "timeout")},
            "avg_reward": float(g["reward"].mean()),
            "avg_steps": float(g["steps"].mean()),
            "avg_delta_v_mps": float(g["delta_v_mps"].mean()),
            "avg_min_distance_m": float(g["min_distance_m"].mean()),
            "fuel_used_kg": float(g["fuel_used_kg"].mean()),
            "reward_components": {
                **{c: float(g[f"r_{c}"].mean()) for c in COMPONENTS},
                "total": float(g["reward"].mean()),
            },
            "dv_bound_mps_mean": float(g["dv_bound_mps"].mean()),
            "dv_efficiency": eff,
        }
    return out


def _training_logs(algo: str, params: Params, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng([seed, sum(map(ord, algo))])
    stages = params.training.curriculum
    total = sum(s.steps for s in stages)
    bounds = np.cumsum([s.steps for s in stages])
    rollout = 2048 * 8
    skill = 1.0 if algo == "ppo" else 0.35

    def stage_of(t: int) -> int:
        return int(np.searchsorted(bounds, t, side="left").clip(0, len(stages) - 1))

    prog = []
    for t in range(rollout, total + 1, rollout):
        s = stage_of(t)
        x = t / total
        learn = skill * (1 - math.exp(-4 * x))
        hard = 0.15 * s
        coll = float(np.clip(0.7 - 0.65 * learn + hard * 0.5 + rng.normal(0, 0.03), 0, 1))
        prog.append({"timesteps": t, "stage": stages[s].name,
                     "ep_rew_mean": 800 * learn - 1000 * coll + rng.normal(0, 30),
                     "collision_rate": coll,
                     "dv_mean_mps": 50 + 300 * learn + rng.normal(0, 10)})
    val = []
    for t in range(params.training.eval_every_steps, total + 1, params.training.eval_every_steps):
        s = stage_of(t)
        learn = skill * (1 - math.exp(-4 * t / total))
        sr = float(np.clip(0.2 + 0.75 * learn - 0.05 * s + rng.normal(0, 0.04), 0, 1))
        val.append({"timesteps": t, "stage": stages[s].name, "success_rate": sr,
                    "avg_delta_v_mps": 40 + 400 * learn + rng.normal(0, 15),
                    "avg_reward": 1e6 * learn + rng.normal(0, 5e4)})
    return pd.DataFrame(prog), pd.DataFrame(val)


def write_synthetic_inputs(
    root: str | Path,
    params: Params | None = None,
    *,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    episodes: int = 20,
    max_steps: int = 50,
    seed: int = 0,
    training_logs: Sequence[str] = ("ppo",),
    timeout_offset_m: float = 8000.0,
) -> SyntheticPaths:
    """Write a synthetic set of the report stage's inputs under `root` (see module doc)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    params = params or Params()
    dt = params.physics.control_interval_s
    r_eff = params.scenario.r_eff_m
    bps = _blueprints(episodes, seed, dt, max_steps, r_eff)
    ep_rows = []
    tele_dir = root / "data" / "telemetry"
    for key in controllers:
        frames = []
        for bp in bps:
            ep, tel = _simulate(key, bp, params, max_steps, dt, timeout_offset_m)
            ep_rows.append(ep)
            frames.append(tel)
        tel = pd.concat(frames, ignore_index=True)
        part = tele_dir / f"controller={key}"
        part.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pandas(tel, preserve_index=False), part / "part-0.parquet")
    episodes_df = pd.DataFrame(ep_rows)
    ep_path = root / "data" / "eval" / "episodes.parquet"
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    episodes_df.to_parquet(ep_path, index=False)
    metrics = metrics_from_episodes(episodes_df)
    m_path = root / "reports" / "metrics.json"
    m_path.parent.mkdir(parents=True, exist_ok=True)
    m_path.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    models = root / "models"
    for algo in training_logs:
        prog, val = _training_logs(algo, params, seed)
        (models / algo).mkdir(parents=True, exist_ok=True)
        prog.to_csv(models / algo / "progress.csv", index=False)
        val.to_csv(models / algo / "validation.csv", index=False)
    return SyntheticPaths(root=root, metrics=m_path, episodes=ep_path, telemetry=tele_dir,
                          models=models)
