"""Seeding and the training envs' params (see training.common for the whole story)."""

from __future__ import annotations

import random

import numpy as np
import torch

from satavoid.config import Params
from satavoid.determinism import deterministic_torch


# --------------------------------------------------------------------------- seeding
def seed_everything(seed: int, torch_threads: int = 1) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (SB3 samples from the global RNG)
    torch.manual_seed(seed)
    deterministic_torch(torch_threads)


def env_seed(params: Params) -> int:
    s = params.training.env_seed
    return int(s) if s is not None else int(params.scenario.train.seed)


def training_env_params(params: Params, algo: str) -> Params:
    """Params of `algo`'s training envs: env.max_steps replaced by its training episode
    length (Params.training_episode_steps)."""
    n = params.training_episode_steps(algo)
    if n == params.env.max_steps:
        return params
    return params.model_copy(update={"env": params.env.model_copy(update={"max_steps": n})})
