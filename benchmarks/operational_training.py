"""PPO training throughput on the operational profile's environment (issue 17: the profile
supports 1M training steps of PPO in under 20 minutes on this machine).

SB3 PPO with the paper-profile hyperparameters (params.training.ppo: net_arch, n_steps,
batch_size, n_epochs, lr, gamma, ..., torch threads) on `OperationalVecEnv` (one decision
per CDM, linear STM model; satavoid.operational.env) for --steps steps, timed around
learn(); the 1M-step time is extrapolated linearly from the measured rate (PPO's cost per
step is flat: the same rollout and the same epochs per update). --steps 1000000 measures it.

    python benchmarks/operational_training.py [--steps 200000] [--n-envs 8] [--params P]
-> benchmarks/results/operational_training.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

TARGET_S = 20 * 60.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--params", default=None)
    ap.add_argument("--out", default="benchmarks/results/operational_training.json")
    args = ap.parse_args()

    from stable_baselines3 import PPO

    from satavoid.config import load_params
    from satavoid.determinism import deterministic_torch
    from satavoid.fileio import atomic_write_text
    from satavoid.operational.env import OperationalVecEnv

    params = load_params(args.params)
    c = params.training.ppo
    deterministic_torch(params.training.torch_threads)
    env = OperationalVecEnv(params, args.n_envs)
    arch = list(c.net_arch)
    model = PPO("MlpPolicy", env, learning_rate=c.learning_rate, n_steps=c.n_steps,
                batch_size=c.batch_size, n_epochs=c.n_epochs, gamma=c.gamma,
                gae_lambda=c.gae_lambda, clip_range=c.clip_range, ent_coef=c.ent_coef,
                vf_coef=c.vf_coef, max_grad_norm=c.max_grad_norm, target_kl=c.target_kl,
                policy_kwargs={"net_arch": {"pi": arch, "vf": arch},
                               "log_std_init": c.log_std_init},
                seed=c.seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    wall = time.perf_counter() - t0
    steps = int(model.num_timesteps)
    rate = steps / wall
    per_1m = 1_000_000 / rate
    out = {
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(),
                    "load_avg_1m": os.getloadavg()[0]},
        "settings": {"steps": steps, "n_envs": args.n_envs, "net_arch": arch,
                     "n_steps": c.n_steps, "batch_size": c.batch_size, "n_epochs": c.n_epochs,
                     "torch_threads": params.training.torch_threads},
        "wall_s": round(wall, 1), "steps_per_s": round(rate, 1),
        "extrapolated_1m_s": round(per_1m, 1), "target_1m_s": TARGET_S,
        "pass": per_1m < TARGET_S,
    }
    atomic_write_text(Path(args.out), json.dumps(out, indent=2) + "\n")
    print(f"operational PPO: {steps} steps in {wall:.1f} s = {rate:.0f} steps/s; 1M steps "
          f"~{per_1m / 60:.1f} min ({'PASS' if out['pass'] else 'FAIL'} < 20 min); "
          f"load average {out['machine']['load_avg_1m']:.1f} -> {args.out}")


if __name__ == "__main__":
    main()
