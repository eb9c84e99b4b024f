"""PPO, the paper's agent: SB3 PPO("MlpPolicy") on SatAvoidVecEnv with the train reward.

Hyperparameters from params.training.ppo (paper: pi and vf MLPs [256, 256, 128], n_steps
2048, batch 256, 10 epochs, lr 3e-4 constant, ent 0.01, vf 0.5, max_grad_norm 0.5,
gamma 0.995, gae_lambda 0.95, clip 0.2, target_kl 0.01, 8 envs, CPU, 1,000,000 steps).
The policy is `satavoid.controllers.policies.DeadbandPolicy` (MlpPolicy + the throttle
deadband training.ppo.action_deadband, the conjunction gate training.ppo.threat_gate and
the throttle authority training.ppo.action_scale, satavoid.env.action): its deterministic
predict is the throttle flown; training rollouts send raw samples through the same head.
Curriculum, validation, tracking, checkpoints and outputs: satavoid.training.common.
SB3 trains whole rollouts, so the run ends at the first multiple of n_steps * n_envs at or
past total_timesteps (1,015,808 for the defaults).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from stable_baselines3 import PPO

from satavoid.config import Params, resolve_params
from satavoid.controllers.learned import sample_head
from satavoid.controllers.policies import DeadbandPolicy
from satavoid.env.action import PPO_HEAD_KWARGS
from satavoid.env.vec_env import ActionHeadVecEnv
from satavoid.training.common import AlgoSpec, TrainResult, run_training


def make_model(params: Params, env, tensorboard_log: str | None = None) -> PPO:
    c = params.training.ppo
    arch = list(c.net_arch)
    return PPO(
        DeadbandPolicy,  # SB3's MlpPolicy + the deadband, saved in the zip
        env,
        learning_rate=c.learning_rate,
        n_steps=c.n_steps,
        batch_size=c.batch_size,
        n_epochs=c.n_epochs,
        gamma=c.gamma,
        gae_lambda=c.gae_lambda,
        clip_range=c.clip_range,
        ent_coef=c.ent_coef,
        vf_coef=c.vf_coef,
        max_grad_norm=c.max_grad_norm,
        target_kl=c.target_kl,
        policy_kwargs={"net_arch": {"pi": arch, "vf": arch}, "log_std_init": c.log_std_init,
                       **{k: getattr(c, k) for k in PPO_HEAD_KWARGS}},
        tensorboard_log=tensorboard_log,
        seed=c.seed,
        device="cpu",
        verbose=0,
    )


def load_model(path: str | Path, env=None) -> PPO:
    # force_reset=False keeps the saved last observation: the restored env continues it
    return PPO.load(str(path), env=env, device="cpu", force_reset=False)


def spec(params: Params) -> AlgoSpec:
    head = sample_head(params, "ppo")  # raw Gaussian samples -> throttle
    return AlgoSpec(name="ppo", cfg=params.training.ppo, make_model=make_model,
                    load_model=load_model, wrap_env=lambda env: ActionHeadVecEnv(env, head),
                    log_every=None, tb_log_interval=1)


def train(params: Params, out_dir: str | Path | None = None, work_dir: str | Path | None = None,
          resume: bool = True, callbacks: Sequence = (), verbose: bool = True) -> TrainResult:
    """Train PPO -> out_dir (default models/ppo); resumes from work_dir's checkpoint
    (default <training.cache_dir>/ppo) when it matches the params hash. `params`: a Params
    or a params file."""
    params = resolve_params(params)
    return run_training(spec(params), params, out_dir=out_dir, work_dir=work_dir,
                        resume=resume, callbacks=callbacks, verbose=verbose)
