"""DQN baseline: SB3 DQN over a discrete-action wrapper of SatAvoidVecEnv.

Actions {0, +-a0 ex, +-a0 ey, +-a0 ez} (satavoid.controllers.learned.dqn_action_table,
a0 = params.training.dqn.a0), MLP [64, 64], the same train reward, curriculum, validation,
tracking and checkpoints as PPO (satavoid.training.common); hyperparameters from
params.training.dqn. Resume checkpoints include the replay buffer (its filled part), so a
resumed run is the uninterrupted one; at the default 200k transitions of 135 float32
observations (env.relative_slots 8; and as many next observations) that is ~0.2 GB per
checkpoint in the cache directory (~2.6 GB with all 100 slots).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from gymnasium import spaces
from stable_baselines3 import DQN

from satavoid.config import Params, resolve_params
from satavoid.controllers.learned import dqn_action_table, table_head
from satavoid.env.vec_env import ActionHeadVecEnv
from satavoid.training.common import AlgoSpec, TrainResult, run_training


class DiscreteActionVecEnv(ActionHeadVecEnv):
    """Discrete(7) actions over a SatAvoidVecEnv: action k -> dqn_action_table(a0)[k]."""

    def __init__(self, venv, a0: float):
        self.table = dqn_action_table(a0)
        super().__init__(venv, table_head(self.table), spaces.Discrete(len(self.table)))


def make_model(params: Params, env, tensorboard_log: str | None = None) -> DQN:
    c = params.training.dqn
    return DQN(
        "MlpPolicy",
        env,
        learning_rate=c.learning_rate,
        buffer_size=c.buffer_size,
        learning_starts=c.learning_starts,
        batch_size=c.batch_size,
        gamma=c.gamma,
        train_freq=c.train_freq,
        gradient_steps=c.gradient_steps,
        target_update_interval=c.target_update_interval,
        exploration_fraction=c.exploration_fraction,
        exploration_final_eps=c.exploration_final_eps,
        max_grad_norm=c.max_grad_norm,
        policy_kwargs={"net_arch": list(c.net_arch)},
        tensorboard_log=tensorboard_log,
        seed=c.seed,
        device="cpu",
        verbose=0,
    )


def load_model(path: str | Path, env=None) -> DQN:
    return DQN.load(str(path), env=env, device="cpu", force_reset=False)


def spec(params: Params) -> AlgoSpec:
    c = params.training.dqn
    return AlgoSpec(name="dqn", cfg=c, make_model=make_model, load_model=load_model,
                    wrap_env=lambda env: DiscreteActionVecEnv(env, c.a0),
                    log_every=c.log_every_steps,
                    replay_buffer=True, tb_log_interval=4)


def train(params: Params, out_dir: str | Path | None = None, work_dir: str | Path | None = None,
          resume: bool = True, callbacks: Sequence = (), verbose: bool = True) -> TrainResult:
    """Train DQN -> out_dir (default models/dqn); resumes from work_dir's checkpoint
    (default <training.cache_dir>/dqn) when it matches the params hash. `params`: a Params
    or a params file."""
    params = resolve_params(params)
    return run_training(spec(params), params, out_dir=out_dir, work_dir=work_dir,
                        resume=resume, callbacks=callbacks, verbose=verbose)
