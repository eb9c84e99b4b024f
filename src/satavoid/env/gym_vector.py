"""The gymnasium (1.x) VectorEnv of satavoid/SatAvoid-v0: num_envs episodes in one BatchedCore.

    gymnasium.make_vec("satavoid/SatAvoid-v0", num_envs=8,
                       vectorization_mode="vector_entry_point", params=...)

It is what a gymnasium.vector.SyncVectorEnv of num_envs SatAvoidEnv (each behind
gymnasium.make's TimeLimit) returns, observation for observation, reward for reward, info
for info (tested), stepped as one batch: one integration of all episodes per step instead of
num_envs. (SatAvoidVecEnv, in vec_env.py, is the stable-baselines3 VecEnv used for training.)

- Autoreset (metadata["autoreset_mode"]): NEXT_STEP by default, as gymnasium's own vector
  envs: the step after an episode ends resets that sub-env (its action is ignored; reward 0,
  terminated and truncated false, the reset's info). SAME_STEP: the ended episode's last
  observation and info go to info["final_obs"] / info["final_info"] and the new episode's
  first observation is returned at once. DISABLED: call reset(options={"reset_mask": m}).
- Scenarios: reset(seed=s) makes sub-env i play stream s + i from its start (a list of seeds:
  one per sub-env; None in the list continues that sub-env's stream), exactly as SyncVectorEnv
  seeds its sub-envs. Unseeded, the first reset deals the split out: sub-env i plays the
  split's episodes i, i + n, i + 2n, ... (SyncVectorEnv's unseeded sub-envs would all play
  the same episodes). The reset info's blueprint_id names each scenario (docs/env.md).
- Time limit: max_episode_steps (make_vec passes the registered value unless given one;
  None or -1: none) truncates an episode as gymnasium's TimeLimit does; the env's own end
  at params env.max_steps stands either way.
- Infos: a dict of arrays (num_envs,) with a boolean mask `_key` per key, as gymnasium's
  vector envs build them: the step keys, is_success on rows whose episode ended, blueprint_id
  on rows that were reset.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from satavoid import ENV_ID
from satavoid.config import Params, resolve_params
from satavoid.env.core import BatchedCore
from satavoid.env.gym_env import (
    check_time_limit,
    ended,
    final_info_columns,
    scenario_id,
    step_info_columns,
)
from satavoid.env.observation import CLIP, obs_dim, observe
from satavoid.scenario.generator import ScenarioGenerator, Stage


def _column(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """One info key as gymnasium's VectorEnv._add_info batches it: float64, bool or object
    (strings), the rows outside `mask` zero / False / None."""
    if values.dtype == object:
        out = np.full(len(values), None, dtype=object)
        out[mask] = values[mask]
        return out
    return np.where(mask, values, np.zeros((), values.dtype))


def _add_columns(infos: dict, cols: dict[str, np.ndarray], mask: np.ndarray) -> dict:
    if mask.any():
        for k, v in cols.items():
            infos[k] = _column(v, mask)
            infos[f"_{k}"] = mask.copy()
    return infos


class SatAvoidVectorEnv(VectorEnv):
    def __init__(self, num_envs: int = 1, params: Params | str | None = None,
                 reward_set: str = "train", split: str = "train", stage: Stage | None = None,
                 max_episode_steps: int | None = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: the vector env does not render; "
                             f"render a single env (gymnasium.make({ENV_ID!r}, "
                             "render_mode='rgb_array'))")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.params = params = resolve_params(params)
        self.num_envs = n = int(num_envs)
        self.reward_set = reward_set
        self.split = split
        self.stage = stage or Stage(name=split)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        if max_episode_steps is not None and int(max_episode_steps) == -1:
            max_episode_steps = None
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1, -1 or None, got "
                             f"{max_episode_steps}")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        check_time_limit(params, self.max_episode_steps,
                         gymnasium.spec(ENV_ID).max_episode_steps)
        # the single env's capacity, so that every row computes what a SatAvoidEnv computes
        self.core = BatchedCore(params, n, reward_set, capacity=params.scenario.max_debris)
        self.generator = ScenarioGenerator(params)
        self.single_observation_space = spaces.Box(-CLIP, CLIP, shape=(obs_dim(params),),
                                                   dtype=np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        split_seed = self.generator.split_seed(split)
        # per sub-env: stream seed, next position, stride (unseeded: the split dealt out)
        self._stream = np.full(n, split_seed, dtype=np.int64)
        self._next = np.arange(n, dtype=np.int64)
        self._stride = np.full(n, n, dtype=np.int64)
        self._elapsed = np.zeros(n, dtype=np.int64)
        self._pending = np.zeros(n, dtype=bool)  # ended, not yet reset
        self._loaded = False

    # ------------------------------------------------------------------ scenarios
    def set_stage(self, stage: Stage | None = None, **changes) -> None:
        """Curriculum parameters for the next draws (episodes under way finish as drawn)."""
        self.stage = replace(stage or self.stage, **changes)

    def _load(self, rows: np.ndarray) -> np.ndarray:
        """Draw and load the next scenario of each row's stream; their blueprint ids."""
        bps, ids = [], np.full(self.num_envs, None, dtype=object)
        for i in rows:
            bp = self.generator.draw(int(self._stream[i]), int(self._next[i]),
                                     stage=self.stage, split=self.split)
            self._next[i] += self._stride[i]
            bps.append(bp)
            ids[i] = scenario_id(self.params, bp, self.stage.collision_probability)
        self.core.load(rows, bps)
        self._elapsed[rows] = 0
        self._pending[rows] = False
        self._loaded = True
        return ids

    def _reset_infos(self, infos: dict, ids: np.ndarray, mask: np.ndarray) -> dict:
        return _add_columns(infos, {"blueprint_id": ids}, mask)

    # ------------------------------------------------------------------ VectorEnv API
    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        super().reset(seed=seed if isinstance(seed, int | np.integer) else None)
        n = self.num_envs
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"unknown reset option(s) {', '.join(map(repr, options))}; "
                             "SatAvoidVectorEnv.reset takes: reset_mask")
        if mask is None:
            mask = np.ones(n, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) "
                                 f"with a True value, got {mask!r}")
        if seed is not None:
            seeds = [seed + i for i in range(n)] if isinstance(seed, int | np.integer) \
                else list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset(seed=[...]) needs one seed per sub-env ({n}), got "
                                 f"{len(seeds)}")
            for i, s in enumerate(seeds):
                if s is not None and mask[i]:
                    self._stream[i], self._next[i], self._stride[i] = int(s), 0, 1
        rows = np.nonzero(mask)[0]
        ids = self._load(rows)
        return observe(self.core), self._reset_infos({}, ids, mask)

    def step(self, actions):
        if not self._loaded:
            raise RuntimeError("step() before reset()")
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, 3):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        pending = self._pending.copy()
        if self.autoreset_mode == AutoresetMode.DISABLED and pending.any():
            raise RuntimeError(f"sub-envs {np.nonzero(pending)[0].tolist()} ended; reset them "
                               "(reset(options={'reset_mask': ...})) before stepping")
        res = self.core.step(a)
        self._elapsed += 1
        stepped = ~pending
        terminated = res.terminated & stepped
        truncated = res.truncated.copy()
        if self.max_episode_steps is not None:
            truncated |= self._elapsed >= self.max_episode_steps
        truncated &= stepped
        reward = np.where(stepped, res.reward, 0.0)
        done = terminated | truncated
        cols = step_info_columns(res, self.core)
        final = final_info_columns(res)
        fin = ended(res) & stepped
        infos: dict = {}
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            obs = observe(self.core)
            if done.any():
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.nonzero(done)[0]:
                    final_obs[i] = obs[i]
                fi = _add_columns({}, cols, done)
                fi = _add_columns(fi, final, fin)
                infos.update(final_obs=final_obs, _final_obs=done.copy(), final_info=fi,
                             _final_info=done.copy())
            _add_columns(infos, cols, stepped & ~done)
            if done.any():
                ids = self._load(np.nonzero(done)[0])
                self._reset_infos(infos, ids, done)
                obs = observe(self.core)
        else:
            _add_columns(infos, cols, stepped)
            _add_columns(infos, final, fin)
            if pending.any():  # NEXT_STEP: the sub-envs that ended last step start anew
                ids = self._load(np.nonzero(pending)[0])
                self._reset_infos(infos, ids, pending)
            obs = observe(self.core)
            self._pending = done
        return obs, reward, terminated, truncated, infos

    def close_extras(self, **kwargs) -> None:
        pass
