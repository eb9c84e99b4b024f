"""Deterministic evaluation runner: every controller on the same blueprints, batched.

Each controller gets fresh BatchedCore instances (one per chunk of `batch_size` episodes)
loaded from the same blueprints, with the eval reward set. The runner only calls
controller.act / core.step and records what the core reports.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from satavoid.config import Params, resolve_params
from satavoid.controllers.base import Controller
from satavoid.env.core import COLLISION, OUTCOMES, BatchedCore
from satavoid.env.reward import COMPONENTS
from satavoid.evaluation.risk_eval import RiskTracker
from satavoid.evaluation.telemetry import TelemetryWriter
from satavoid.scenario.blueprint import Blueprint


def _telemetry_cols(core: BatchedCore, res, idx: np.ndarray, episode_ids: np.ndarray,
                    bp_ids: np.ndarray, pc_top: np.ndarray) -> dict[str, np.ndarray]:
    ar, av = core.agent_r[idx], core.agent_v[idx]
    near = res.nearest[idx]
    has = near >= 0
    deb = core.debris_r[idx, np.maximum(near, 0)]
    deb = np.where(has[:, None], deb, np.nan)
    off = core.offset_rtn()[idx]
    cols = {
        "episode": episode_ids[idx].astype(np.int64),
        "blueprint_id": bp_ids[idx],
        "step": core.steps[idx].astype(np.int64),
        "t_s": core.t[idx].copy(),
        "r_x_m": ar[:, 0], "r_y_m": ar[:, 1], "r_z_m": ar[:, 2],
        "v_x_mps": av[:, 0], "v_y_mps": av[:, 1], "v_z_mps": av[:, 2],
        "action_x": res.action[idx, 0], "action_y": res.action[idx, 1],
        "action_z": res.action[idx, 2],
        "dv_step_mps": res.dv_mps[idx], "dv_cum_mps": core.dv_cum[idx].copy(),
        "fuel_kg": core.fuel[idx].copy(),
        "d_min_m": res.d_min_m[idx], "d_min_episode_m": core.d_min_ep[idx].copy(),
        "projected_miss_m": res.projected_miss_m[idx],
        "closing_speed_mps": res.closing_speed_mps[idx],
        "nearest_debris": near.astype(np.int64),
        "debris_x_m": deb[:, 0], "debris_y_m": deb[:, 1], "debris_z_m": deb[:, 2],
        "offset_r_m": off[:, 0], "offset_t_m": off[:, 1], "offset_n_m": off[:, 2],
        "reward": res.reward[idx],
        "pc_top": pc_top[idx],
    }
    for c in COMPONENTS:
        cols[f"r_{c}"] = res.components[c][idx]
    return cols


def run_controller(
    params: Params,
    controller: Controller,
    blueprints: list[Blueprint],
    *,
    batch_size: int = 250,
    telemetry: TelemetryWriter | None = None,
    dv_bounds: np.ndarray | None = None,
    pc_initial: np.ndarray | None = None,
    risk: bool = True,
    progress=None,
) -> pd.DataFrame:
    """Run `controller` on every blueprint; one row per episode (docs/contracts.md).

    risk: track collision probability (satavoid.evaluation.risk_eval.RiskTracker): the
    telemetry's pc_top and the episodes' pc_final; pc_initial (per blueprint, the no-action
    Pc of its planned threats) is copied into the episode rows."""
    params = resolve_params(params)
    rows = []
    for start in range(0, len(blueprints), batch_size):
        chunk = blueprints[start:start + batch_size]
        B = len(chunk)
        cap = max(max(bp.n_debris for bp in chunk), 1)
        core = BatchedCore(params, B, "eval", capacity=cap, track_risk=risk)
        slots = np.arange(B)
        core.load(slots, chunk)
        tracker = RiskTracker(core, params) if risk else None
        controller.reset(core, slots)
        episode_ids = np.arange(start, start + B)
        bp_ids = np.array([bp.blueprint_id for bp in chunk], dtype=object)
        ret = np.zeros(B)
        comp = {c: np.zeros(B) for c in COMPONENTS}
        coll_step = np.full(B, -1, dtype=np.int64)
        while core.active.any():
            action = controller.act(core)
            res = core.step(action)
            act = res.was_active
            ret += res.reward
            for c in COMPONENTS:
                comp[c] += res.components[c]
            coll_step = np.where(act & (res.outcome == COLLISION), core.steps, coll_step)
            pc_top = tracker.step() if tracker is not None else np.full(B, np.nan)
            if telemetry is not None:
                telemetry.add(_telemetry_cols(core, res, np.nonzero(act)[0], episode_ids, bp_ids,
                                              pc_top))
            if progress is not None:
                progress.update(int(np.sum(act & ~core.active)))
        pc_final = tracker.pc_final() if tracker is not None else np.full(B, np.nan)
        for i, bp in enumerate(chunk):
            outcome = OUTCOMES[int(core.outcome[i])]
            row = {
                "controller": controller.name,
                "episode": int(episode_ids[i]),
                "blueprint_id": bp.blueprint_id,
                "seed": int(bp.seed),
                "outcome": outcome,
                "success": outcome != "collision",
                "steps": int(core.steps[i]),
                "reward": float(ret[i]),
            }
            for c in COMPONENTS:
                row[f"r_{c}"] = float(comp[c][i])
            row.update(
                delta_v_mps=float(core.dv_cum[i]),
                min_distance_m=float(core.d_min_ep[i]),
                fuel_used_kg=float(core.fuel0[i] - core.fuel[i]),
                collision_step=int(coll_step[i]),
                dv_bound_mps=float(dv_bounds[start + i]) if dv_bounds is not None else np.nan,
                pc_initial=float(pc_initial[start + i]) if pc_initial is not None else np.nan,
                pc_final=float(pc_final[i]),
            )
            rows.append(row)
    return pd.DataFrame(rows)
