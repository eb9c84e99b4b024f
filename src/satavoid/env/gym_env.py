"""Gymnasium front-end: one episode over a BatchedCore of size 1 (docs/env.md).

What a reset plays: the env walks a stream of generator draws; stream s, position i is
`ScenarioGenerator(params).draw(s, i, stage, split)`. The split's own stream (seed
scenario.<split>.seed) is the default, so unseeded resets play the split's episodes in order,
the same blueprints `build_blueprints` stores for these params. reset(seed=s) starts stream s
at position 0; options={"index": i} moves to position i of the stream; options={"blueprint":
bp} plays bp instead of a draw. The reset info's blueprint_id names exactly what was played
(`scenario_id`).
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from satavoid import ENV_METADATA
from satavoid.config import Params, resolve_params
from satavoid.env.core import COLLISION, OUTCOMES, RUNNING, SUCCESS, BatchedCore, StepResult
from satavoid.env.observation import CLIP, obs_dim, observe
from satavoid.scenario.blueprint import Blueprint, BlueprintError
from satavoid.scenario.generator import SPLITS, ScenarioGenerator, Stage

RESET_OPTIONS = ("blueprint", "index")


# --------------------------------------------------------------------------- infos
def step_info_columns(res: StepResult, core: BatchedCore) -> dict[str, np.ndarray]:
    """The step info of every episode as columns (B,): each reward component, the geometry,
    delta-v and fuel (float64), `outcome` (str, object array) and `collided` (bool)."""
    cols = dict(res.components)
    cols.update(
        d_t=res.d_min_m,
        projected_miss_m=res.projected_miss_m,
        closing_speed_mps=res.closing_speed_mps,
        dv_mps=res.dv_mps,
        delta_v_cum_mps=core.dv_cum.copy(),
        fuel_kg=core.fuel.copy(),
    )
    cols["outcome"] = np.array([OUTCOMES[o] for o in res.outcome.tolist()], dtype=object)
    cols["collided"] = res.outcome == COLLISION
    return cols


def ended(res: StepResult) -> np.ndarray:
    """(B,) bool: the episode ended on this step (it was running and now has an outcome)."""
    return res.was_active & (res.outcome != RUNNING)


def final_info_columns(res: StepResult) -> dict[str, np.ndarray]:
    """Keys only the final step's info carries: is_success (the mission outcome
    "success": no collision, inside the station-keeping tolerance at the end, fuel left)."""
    return {"is_success": res.outcome == SUCCESS}


def step_infos(res: StepResult, core: BatchedCore) -> list[dict]:
    """The per-step info dict of every episode (docs/env.md, "Step info"), plus the final
    keys ("Final step info") on the step an episode ends."""
    cols = step_info_columns(res, core)
    names = list(cols)
    rows = [dict(zip(names, row)) for row in zip(*(cols[k].tolist() for k in names))]
    done = ended(res)
    if done.any():
        final = final_info_columns(res)
        for b in np.nonzero(done)[0]:
            rows[b].update({k: v[b].item() for k, v in final.items()})
    return rows


# --------------------------------------------------------------------------- scenario ids
def _num(x: float) -> str:
    s = repr(float(x))
    return s[:-2] if s.endswith(".0") else s


def scenario_id(params: Params, bp: Blueprint, collision_probability: float | None = None
                ) -> str:
    """The name of the scenario `bp` (docs/env.md, "What a seed selects").

    `train-00012` is episode 12 of the train split: `draw(scenario.train.seed, 12)` with the
    split's own scenario parameters, the blueprint build_blueprints stores for these params.
    Anything else is spelled out after it: `/seed=S` (a draw from stream S, not the split's
    seed), `/stage=NAME` (a curriculum stage), `/collision_probability=P` and
    `/debris_radius_m=R` (stage overrides that change the draw). Blueprints of other splits
    (hand-made ones, tests) keep their own id."""
    bid = bp.blueprint_id
    if bp.split not in SPLITS:
        return bid
    sc = params.scenario
    parts = []
    if bp.seed != getattr(sc, bp.split).seed:
        parts.append(f"seed={bp.seed}")
    if bp.stage != bp.split:
        parts.append(f"stage={bp.stage}")
    if collision_probability is not None and collision_probability != sc.collision.probability:
        parts.append(f"collision_probability={_num(collision_probability)}")
    if bp.debris_radius_m != sc.debris_radius_m:
        parts.append(f"debris_radius_m={_num(bp.debris_radius_m)}")
    return "/".join([bid, *parts])


def check_time_limit(params: Params, limit: int | None, registered: int | None) -> None:
    """Warn when a TimeLimit of `limit` steps (the registered max_episode_steps) would cut
    the params' episodes short: the env's own end (env.max_steps) would never be reached."""
    if limit is None or limit < 0 or limit != registered or limit >= params.env.max_steps:
        return
    n = params.env.max_steps
    warnings.warn(
        f"params env.max_steps is {n} but satavoid/SatAvoid-v0 is registered with "
        f"max_episode_steps={limit}: gymnasium's TimeLimit cuts these episodes at step "
        f"{limit}, before they end (their outcome stays 'running'). Pass "
        f"max_episode_steps={n} (or -1: no TimeLimit) to gymnasium.make / make_vec; ignore "
        "this warning if you did.", UserWarning, stacklevel=4)


def check_reset_index(index) -> int:
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or index < 0:
        raise ValueError(f"reset options['index'] must be an integer >= 0 (a position in the "
                         f"scenario stream), got {index!r}")
    return int(index)


def as_blueprint(bp) -> Blueprint:
    if isinstance(bp, dict):
        return Blueprint.from_record(bp)
    if not isinstance(bp, Blueprint):
        raise BlueprintError(f"options['blueprint'] must be a Blueprint, got "
                             f"{type(bp).__name__}")
    return bp


# --------------------------------------------------------------------------- the env
class SatAvoidEnv(gym.Env):
    """`gymnasium.make("satavoid/SatAvoid-v0")` (docs/env.md).

    reset(seed=s) plays stream s from its start (then s, next index, ...); unseeded, the
    split's own stream; options={"index": i} jumps to position i of the current stream;
    options={"blueprint": bp} replays bp exactly; set_stage() changes curriculum parameters
    for the next reset. render_mode="rgb_array": render() returns the encounter as an
    (HEIGHT_PX, WIDTH_PX, 3) uint8 frame (satavoid.env.render).
    """

    metadata = ENV_METADATA

    def __init__(self, params: Params | None = None, reward_set: str = "train",
                 split: str = "train", stage: Stage | None = None,
                 render_mode: str | None = None):
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported: SatAvoidEnv "
                             f"renders {self.metadata['render_modes']} (gymnasium.make("
                             "..., render_mode='rgb_array_list') collects the frames)")
        self.params = resolve_params(params)  # a Params, a params file, or None: defaults
        self.reward_set = reward_set
        self.split = split
        self.stage = stage or Stage(name=split)
        self.render_mode = render_mode
        self.core = BatchedCore(self.params, 1, reward_set,
                                capacity=self.params.scenario.max_debris)
        self.generator = ScenarioGenerator(self.params)
        n = obs_dim(self.params)
        self.observation_space = spaces.Box(-CLIP, CLIP, shape=(n,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._stream = self.generator.split_seed(split)
        self._count = 0
        self._renderer = None  # made by the first render()
        self._history = None  # the track the frames draw; kept only when rendering
        self._last_action = None
        self._last_dv = 0.0
        if render_mode is not None:
            from satavoid.env.render import EncounterTrace

            self._history = EncounterTrace()

    def set_stage(self, stage: Stage | None = None, **changes) -> None:
        self.stage = replace(stage or self.stage, **changes)

    @property
    def blueprint(self) -> Blueprint | None:
        return self.core.blueprints[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = [k for k in options if k not in RESET_OPTIONS]
        if unknown:
            raise ValueError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; "
                             f"SatAvoidEnv.reset takes: {', '.join(RESET_OPTIONS)}")
        if "blueprint" in options and "index" in options:
            raise ValueError("reset options 'blueprint' and 'index' exclude each other: a "
                             "blueprint is played instead of the stream's next draw")
        if seed is not None:
            self._stream, self._count = int(seed), 0
        if "index" in options:
            self._count = check_reset_index(options["index"])
        bp = options.get("blueprint")
        if bp is None:
            bp = self.generator.draw(self._stream, self._count, stage=self.stage,
                                     split=self.split)
            self._count += 1
            bid = scenario_id(self.params, bp, self.stage.collision_probability)
        else:
            bp = as_blueprint(bp)
            bid = scenario_id(self.params, bp)
        self.core.load([0], [bp])
        self._last_action, self._last_dv = None, 0.0
        if self._history is not None:
            self._history.clear()
            self._history.record(self.core)
        return observe(self.core)[0], {"blueprint_id": bid}

    def step(self, action):
        a = np.asarray(action, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {a.shape}")
        if not self.core.active[0]:
            raise RuntimeError("step() after the episode ended; call reset()")
        res = self.core.step(a[None])
        obs = observe(self.core)[0]
        if self._history is not None:
            self._history.record(self.core)
            self._last_action, self._last_dv = res.action[0].copy(), float(res.dv_mps[0])
        return (obs, float(res.reward[0]), bool(res.terminated[0]), bool(res.truncated[0]),
                step_infos(res, self.core)[0])

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called on a SatAvoidEnv made without a render_mode; "
                            "make it with render_mode='rgb_array'")
            return None
        if self.core.blueprints[0] is None:
            raise RuntimeError("render() before reset(): there is no encounter to draw")
        from satavoid.env.render import EncounterRenderer, encounter_scene

        if self._renderer is None:
            self._renderer = EncounterRenderer()
        scene = encounter_scene(self.core, self._history, self._last_action, self._last_dv)
        return self._renderer.frame(scene)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
