"""Resume state: checkpoints of the model, env, RNGs and replay buffer (see training.common)."""

from __future__ import annotations

import io
import json
import random
from pathlib import Path

import numpy as np
import torch

from satavoid.config import Params
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.fileio import (
    atomic_write_bytes,
)

LATEST = "latest.json"


def atomic_save_model(model, path: str | Path) -> None:
    """model.save into memory, then one atomic write: readers see the old file or the new."""
    buf = io.BytesIO()
    model.save(buf)
    atomic_write_bytes(path, buf.getvalue())




# --------------------------------------------------------------------------- state snapshots
_ENV_KEYS = ("_seed", "_count", "_ret", "_len", "_actions", "stage")


def vecenv_state(env: SatAvoidVecEnv) -> dict:
    """The VecEnv's stream counters and the episodes under way (the batched core's state)."""
    core = env.core
    return {
        "env": {k: getattr(env, k) for k in _ENV_KEYS},
        "core": {k: v for k, v in vars(core).items() if isinstance(v, np.ndarray)},
        "blueprints": list(core.blueprints),
    }


def restore_vecenv_state(env: SatAvoidVecEnv, state: dict) -> None:
    for k, v in state["env"].items():
        setattr(env, k, v)
    for k, v in state["core"].items():
        setattr(env.core, k, np.array(v, copy=True))
    env.core.blueprints = list(state["blueprints"])
    env._obs = None  # recomputed from the restored core


def rng_state(model) -> dict:
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),  # noqa: NPY002
        "torch": torch.get_rng_state(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }


def restore_rng_state(model, state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    model.action_space.np_random.bit_generator.state = state["action_space"]


_RB_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_replay_buffer(rb, directory: Path) -> None:
    n = rb.buffer_size if rb.full else rb.pos
    for name in _RB_ARRAYS:
        arr = getattr(rb, name, None)
        if arr is not None:
            np.save(directory / f"replay_{name}.npy", arr[:n])
    (directory / "replay.json").write_text(json.dumps({"pos": int(rb.pos),
                                                       "full": bool(rb.full), "n": int(n)}))


def load_replay_buffer(rb, directory: Path) -> None:
    meta = json.loads((directory / "replay.json").read_text())
    n = meta["n"]
    for name in _RB_ARRAYS:
        f = directory / f"replay_{name}.npy"
        if f.exists():
            getattr(rb, name)[:n] = np.load(f)
    rb.pos = meta["pos"]
    rb.full = meta["full"]


def find_checkpoint(work_dir: Path, params: Params, algo: str) -> Path | None:
    """The last checkpoint in work_dir if it belongs to these params and algo, else None."""
    latest = Path(work_dir) / LATEST
    if not latest.exists():
        return None
    try:
        meta = json.loads(latest.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if meta.get("algo") != algo or meta.get("params_hash") != params.hash():
        print(f"[{algo}] checkpoint in {work_dir} is for other params "
              f"({meta.get('params_hash')} != {params.hash()}): starting fresh", flush=True)
        return None
    d = Path(work_dir) / meta["dir"]
    if not ((d / "model.zip").exists() and (d / "state.pkl").exists()):
        return None
    return d
