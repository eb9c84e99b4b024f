"""SB3 VecEnv adapter: n_envs episodes stepped together by one BatchedCore.

Semantics match SB3's DummyVecEnv over n copies of the gym env: auto-reset on done with
`terminal_observation` and a Monitor-style `episode` entry in the info of the finished env.
Env rank i draws its episodes from the stream (seed, i): reproducible for a given seed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvWrapper

from satavoid.config import Params, resolve_params
from satavoid.env.core import BatchedCore
from satavoid.env.gym_env import step_infos
from satavoid.env.observation import CLIP, obs_dim, observe
from satavoid.scenario.generator import ScenarioGenerator, Stage


class SatAvoidVecEnv(VecEnv):
    def __init__(self, params: Params, n_envs: int, reward_set: str = "train",
                 split: str = "train", seed: int | None = None, stage: Stage | None = None,
                 reward_scale: float = 1.0):
        self.params = params = resolve_params(params)
        self.reward_scale = float(reward_scale)  # what the learner sees; infos stay unscaled
        self.core = BatchedCore(params, n_envs, reward_set)
        self.generator = ScenarioGenerator(params)
        self.split = split
        self.stage = stage or Stage(name=split)
        self._seed = int(seed) if seed is not None else self.generator.split_seed(split)
        self._count = np.zeros(n_envs, dtype=np.int64)
        self._ret = np.zeros(n_envs)
        self._len = np.zeros(n_envs, dtype=np.int64)
        self._actions = np.zeros((n_envs, 3))
        self._obs = None  # the observation last returned (current_obs)
        obs_space = spaces.Box(-CLIP, CLIP, shape=(obs_dim(params),), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.render_mode = None
        super().__init__(n_envs, obs_space, act_space)

    # ------------------------------------------------------------------ curriculum
    def set_stage(self, stage: Stage | None = None, **changes) -> None:
        """Curriculum parameters for the next resets (episodes under way finish as drawn)."""
        self.stage = replace(stage or self.stage, **changes)

    def _draw(self, i: int):
        bp = self.generator.draw((self._seed, i), int(self._count[i]), stage=self.stage,
                                 split=self.split)
        self._count[i] += 1
        return bp

    # ------------------------------------------------------------------ VecEnv API
    def seed(self, seed: int | None = None):
        if seed is not None:
            self._seed = int(seed)
            self._count[:] = 0
        return [self._seed] * self.num_envs

    def reset(self):
        bps = [self._draw(i) for i in range(self.num_envs)]
        self.core.load(np.arange(self.num_envs), bps)
        self._ret[:] = 0
        self._len[:] = 0
        self._obs = observe(self.core)
        return self._obs

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions, dtype=float).reshape(self.num_envs, 3)

    def step_wait(self):
        res = self.core.step(self._actions)
        obs = observe(self.core)
        self._ret += res.reward
        self._len += 1
        done = res.terminated | res.truncated
        infos = step_infos(res, self.core)
        idx = np.nonzero(done)[0]
        if len(idx):
            for i in idx:
                infos[i]["terminal_observation"] = obs[i]
                infos[i]["TimeLimit.truncated"] = bool(res.truncated[i] and not res.terminated[i])
                infos[i]["episode"] = {"r": float(self._ret[i]), "l": int(self._len[i])}
            self.core.load(idx, [self._draw(int(i)) for i in idx])
            self._ret[idx] = 0
            self._len[idx] = 0
            obs = observe(self.core)
        self._obs = obs
        return obs, (res.reward * self.reward_scale).astype(np.float32), done, infos

    def current_obs(self) -> np.ndarray:
        """The observation the next actions act on (the last one returned; recomputed from
        the core after a checkpoint restore)."""
        if self._obs is None:
            self._obs = observe(self.core)
        return self._obs

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        out = getattr(self, method_name)(*args, **kwargs)
        return [out] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)


class ActionHeadVecEnv(VecEnvWrapper):
    """The learner's actions through an action head ((network output, the observation it was
    drawn on) -> throttle (n, 3)), satavoid.controllers.learned.sample_head."""

    def __init__(self, venv, head, action_space=None):
        self.head = head
        super().__init__(venv, action_space=action_space or venv.action_space)

    def step_async(self, actions) -> None:
        self.venv.step_async(self.head(actions, self.venv.current_obs()))

    def step_wait(self):
        return self.venv.step_wait()

    def reset(self):
        return self.venv.reset()
