"""Gymnasium front-end: one episode over a BatchedCore of size 1."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from satavoid.config import Params, resolve_params
from satavoid.env.core import COLLISION, OUTCOMES, BatchedCore, StepResult
from satavoid.env.observation import CLIP, obs_dim, observe
from satavoid.scenario.blueprint import Blueprint, BlueprintError
from satavoid.scenario.generator import ScenarioGenerator, Stage


def step_infos(res: StepResult, core: BatchedCore) -> list[dict]:
    """The per-step info dict of every episode: each reward component plus the geometry."""
    cols = {k: v.tolist() for k, v in res.components.items()}
    cols.update(
        d_t=res.d_min_m.tolist(),
        projected_miss_m=res.projected_miss_m.tolist(),
        closing_speed_mps=res.closing_speed_mps.tolist(),
        dv_mps=res.dv_mps.tolist(),
        delta_v_cum_mps=core.dv_cum.tolist(),
        fuel_kg=core.fuel.tolist(),
    )
    outcome = [OUTCOMES[o] for o in res.outcome.tolist()]
    collided = (res.outcome == COLLISION).tolist()
    names = list(cols)
    rows = zip(*(cols[k] for k in names), outcome, collided)
    return [dict(zip(names, row[:-2]), outcome=row[-2], collided=row[-1]) for row in rows]


class SatAvoidEnv(gym.Env):
    """`gymnasium.make("satavoid/SatAvoid-v0")`.

    reset(seed=s) draws from the generator's stream s (then s, next index, ...);
    reset(options={"blueprint": bp}) replays bp exactly; set_stage() changes curriculum
    parameters for the next reset.
    """

    metadata = {"render_modes": []}

    def __init__(self, params: Params | None = None, reward_set: str = "train",
                 split: str = "train", stage: Stage | None = None):
        super().__init__()
        self.params = resolve_params(params)  # a Params, a params file, or None: defaults
        self.reward_set = reward_set
        self.split = split
        self.stage = stage or Stage(name=split)
        self.core = BatchedCore(self.params, 1, reward_set,
                                capacity=self.params.scenario.max_debris)
        self.generator = ScenarioGenerator(self.params)
        n = obs_dim(self.params)
        self.observation_space = spaces.Box(-CLIP, CLIP, shape=(n,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._stream = self.generator.split_seed(split)
        self._count = 0

    def set_stage(self, stage: Stage | None = None, **changes) -> None:
        self.stage = replace(stage or self.stage, **changes)

    @property
    def blueprint(self) -> Blueprint | None:
        return self.core.blueprints[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        bp = options.get("blueprint")
        if bp is None:
            if seed is not None:
                self._stream, self._count = int(seed), 0
            bp = self.generator.draw(self._stream, self._count, stage=self.stage,
                                     split=self.split)
            self._count += 1
        elif isinstance(bp, dict):
            bp = Blueprint.from_record(bp)
        elif not isinstance(bp, Blueprint):
            raise BlueprintError(f"options['blueprint'] must be a Blueprint, got "
                                 f"{type(bp).__name__}")
        self.core.load([0], [bp])
        return observe(self.core)[0], {"blueprint_id": bp.blueprint_id}

    def step(self, action):
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {a.shape}")
        if not self.core.active[0]:
            raise RuntimeError("step() after the episode ended; call reset()")
        res = self.core.step(a[None])
        obs = observe(self.core)[0]
        return (obs, float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]),
                step_infos(res, self.core)[0])
