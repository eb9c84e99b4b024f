"""PPO training throughput: our SatAvoidVecEnv against a zero-cost dummy VecEnv.

Both runs use the same PPO (params.training.ppo: hyperparameters, n_envs, seed, torch
threads) for the same number of steps, one after the other in one process. The dummy env
has the same observation / action spaces and ends every episode after the training episode
length (training.ppo.max_episode_steps, else env.max_steps), as ours does; its observations
and rewards are one rollout of our env's (n_steps vec-steps under random throttles,
recorded before the timing) served from memory in a cycle: what remains is SB3 + torch on
the same kind of data. An all-zero dummy, run once for reference, makes PPO's train() ~15%
slower for the same epochs and shapes (data-dependent torch cost), which would flatter our
env by ~5 points of overhead.

Reported per run: fps (timesteps / wall time of learn()), the env's own time (step + reset,
timed by a wrapper), the train() time and the rest (policy inference, rollout buffer,
callbacks). env_overhead = 1 - fps_ours / fps_dummy (target < 25 %); env_share = env time /
wall time of our run. Our env runs the first curriculum stage (training starts there).

PPO's target_kl early stopping ends an update after a data-dependent number of epochs (on
all-zero data it stopped after 12 of 30 epochs; on the replayed data 30, on ours 26), which
makes one side look cheaper for a reason that has nothing to do with the env. The
headline comparison (`matched_epochs`) therefore runs both with target_kl off, i.e. exactly
n_epochs per update and identical gradient work; `paper_target_kl` repeats the pair with
the params' target_kl for reference. `epochs_run` records what each run did.

The matched-epochs pair is repeated (--repeats, default 5, back to back) and the median
repeat is the headline. Beside it, the same overhead with train()
charged at the dummy's time for both (matched epochs: identical gradient work, whose time
varies +-10% from run to run here), which removes that noise from the comparison.

    python benchmarks/training_fps.py [--steps 49152] [--repeats 5] [--params params.yaml]
-> benchmarks/results/training_fps.json
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from satavoid.config import load_params
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.training import common, ppo

RESULTS = Path(__file__).resolve().parent / "results" / "training_fps.json"


class DummyVecEnv(VecEnv):
    """Zero-cost env of the given spaces with fixed-length episodes. Its observations and
    rewards are zeros, or (`replay`) a recording of our env's, served in a cycle: PPO's
    train() time depends on the data (on all-zero data it was ~15% slower than on ours for
    the same epochs and shapes), so the replayed data make the comparison the env's cost
    alone."""

    def __init__(self, n_envs: int, observation_space, action_space, episode_steps: int,
                 replay: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__(n_envs, observation_space, action_space)
        self.episode_steps = int(episode_steps)
        if replay is None:
            obs = np.zeros((1, n_envs) + observation_space.shape, dtype=np.float32)
            rew = np.zeros((1, n_envs), dtype=np.float32)
        else:
            obs, rew = (np.ascontiguousarray(x, dtype=np.float32) for x in replay)
        self._obs_seq, self._rew_seq = obs, rew
        self._k = 0
        self._t = 0
        self.render_mode = None

    def _next(self):
        self._k = (self._k + 1) % len(self._obs_seq)
        return self._obs_seq[self._k].copy(), self._rew_seq[self._k].copy()

    def reset(self):
        self._t = 0
        self._k = 0
        return self._obs_seq[0].copy()

    def step_async(self, actions) -> None:
        pass

    def step_wait(self):
        self._t += 1
        obs, rew = self._next()
        if self._t >= self.episode_steps:
            self._t = 0
            done = np.ones(self.num_envs, dtype=bool)
            infos = [{"terminal_observation": obs[i], "TimeLimit.truncated": True,
                      "episode": {"r": 0.0, "l": self.episode_steps}}
                     for i in range(self.num_envs)]
        else:
            done = np.zeros(self.num_envs, dtype=bool)
            infos = [{} for _ in range(self.num_envs)]
        return obs, rew, done, infos

    def close(self) -> None:
        pass

    def seed(self, seed=None):
        return [seed] * self.num_envs

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * self.num_envs

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs)] * self.num_envs

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


class TimedVecEnv(VecEnvWrapper):
    """Accumulates the wall time spent inside the wrapped env."""

    def __init__(self, venv):
        super().__init__(venv)
        self.env_s = 0.0

    def reset(self):
        t = time.perf_counter()
        out = self.venv.reset()
        self.env_s += time.perf_counter() - t
        return out

    def step_async(self, actions) -> None:
        t = time.perf_counter()
        self.venv.step_async(actions)
        self.env_s += time.perf_counter() - t

    def step_wait(self):
        t = time.perf_counter()
        out = self.venv.step_wait()
        self.env_s += time.perf_counter() - t
        return out


def with_target_kl(params, target_kl):
    ppo_cfg = params.training.ppo.model_copy(update={"target_kl": target_kl})
    training = params.training.model_copy(update={"ppo": ppo_cfg})
    return params.model_copy(update={"training": training})


def measure(params, env, steps: int) -> dict:
    cfg = params.training.ppo
    common.seed_everything(cfg.seed, params.training.torch_threads)
    timed = TimedVecEnv(env)
    model = ppo.make_model(params, timed)
    train_s = [0.0]
    inner = model.train

    def timed_train() -> None:
        t = time.perf_counter()
        inner()
        train_s[0] += time.perf_counter() - t

    model.train = timed_train
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, log_interval=None)
    wall = time.perf_counter() - t0
    n = int(model.num_timesteps)
    rollouts = n // (cfg.n_steps * cfg.n_envs)
    return {
        "timesteps": n,
        "wall_s": wall,
        "fps": n / wall,
        "env_s": timed.env_s,
        "train_s": train_s[0],
        "other_s": wall - timed.env_s - train_s[0],
        "env_share": timed.env_s / wall,
        "train_share": train_s[0] / wall,
        "epochs_run": int(model._n_updates),
        "epochs_max": rollouts * cfg.n_epochs,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default=None)
    ap.add_argument("--steps", type=int, default=None,
                    help="timesteps per run (default: 3 rollouts = 3 * n_steps * n_envs)")
    ap.add_argument("--repeats", type=int, default=5,
                    help="back-to-back ours / dummy pairs; the median overhead is the headline")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    params = load_params(args.params)
    cfg = params.training.ppo
    steps = args.steps or 3 * cfg.n_steps * cfg.n_envs

    train_params = common.training_env_params(params, "ppo")  # the training episode length
    cur = common.Curriculum(params.training.curriculum)

    def make_ours() -> SatAvoidVecEnv:
        env = SatAvoidVecEnv(train_params, cfg.n_envs, reward_set="train", split="train",
                             seed=common.env_seed(params))
        if cur.phases[0].stage is not None:
            env.set_stage(cur.phases[0].stage)
        return env

    ours_env = make_ours()
    # the dummy replays one rollout of our env's data (random throttles), zero-cost
    rec_env = make_ours()
    rng = np.random.default_rng(0)
    obs_rec, rew_rec = [rec_env.reset()], [np.zeros(cfg.n_envs, np.float32)]
    for _ in range(cfg.n_steps - 1):
        o, r, _, _ = rec_env.step(rng.uniform(-1, 1, (cfg.n_envs, 3)).astype(np.float32))
        obs_rec.append(o)
        rew_rec.append(r)
    rec_env.close()
    shape = (ours_env.observation_space, ours_env.action_space, train_params.env.max_steps)
    dummy_env = DummyVecEnv(cfg.n_envs, *shape, replay=(np.stack(obs_rec), np.stack(rew_rec)))
    zeros_env = DummyVecEnv(cfg.n_envs, *shape)  # the all-zero dummy, for reference

    def run(env, p) -> dict:
        if isinstance(env, SatAvoidVecEnv):
            env.seed(common.env_seed(params))
        return measure(p, env, steps)

    def same_train(a: dict, d: dict) -> float:
        """The overhead with train() charged at the dummy's time for both: with matched
        epochs it is the same gradient work, so their difference (up to +-10% here from run
        to run) is noise; what remains is the env's time and what it adds to the rest."""
        extra = a["env_s"] + a["other_s"] - d["env_s"] - d["other_s"]
        return extra / (d["wall_s"] + extra)

    # headline: matched epochs, ours / dummy back to back, repeated; the median overhead
    matched = with_target_kl(params, None)
    reps = []
    for k in range(args.repeats):
        ours = run(ours_env, matched)
        dummy = run(dummy_env, matched)
        rep = {"ours": ours, "dummy": dummy,
               "env_overhead": 1.0 - ours["fps"] / dummy["fps"],
               "env_overhead_same_train": same_train(ours, dummy)}
        reps.append(rep)
        print(f"[matched_epochs {k + 1}/{args.repeats}] ours {ours['fps']:7.1f} fps (env "
              f"{ours['env_share']:.1%} of wall, {ours['epochs_run']} epochs) | dummy "
              f"{dummy['fps']:7.1f} fps | overhead {rep['env_overhead']:.1%}; with train() at "
              f"the dummy's time {rep['env_overhead_same_train']:.1%}", flush=True)
    order = np.argsort([r["env_overhead"] for r in reps])
    head = reps[int(order[len(order) // 2])]  # the median repeat
    overhead = head["env_overhead"]
    same_med = float(np.median([r["env_overhead_same_train"] for r in reps]))

    zeros = run(zeros_env, matched)
    zeros_overhead = 1.0 - head["ours"]["fps"] / zeros["fps"]
    print(f"[matched_epochs, all-zero dummy] {zeros['fps']:7.1f} fps (train "
          f"{zeros['train_s']:.1f} s vs the replay dummy's {head['dummy']['train_s']:.1f} s) "
          f"| overhead {zeros_overhead:.1%}", flush=True)

    # for reference: the params' target_kl (early stopping makes the dummy's updates shorter)
    paper = with_target_kl(params, cfg.target_kl)
    ours_kl, dummy_kl = run(ours_env, paper), run(dummy_env, paper)
    paper_pair = {"target_kl": cfg.target_kl, "ours": ours_kl, "dummy": dummy_kl,
                  "env_overhead": 1.0 - ours_kl["fps"] / dummy_kl["fps"]}
    print(f"[paper_target_kl] ours {ours_kl['fps']:7.1f} fps ({ours_kl['epochs_run']} epochs) "
          f"| dummy {dummy_kl['fps']:7.1f} fps ({dummy_kl['epochs_run']} epochs) | overhead "
          f"{paper_pair['env_overhead']:.1%}", flush=True)
    ours_env.close()
    result = {
        "benchmark": "ppo_training_fps",
        "steps_per_run": steps,
        "repeats": args.repeats,
        "fps_ours": head["ours"]["fps"],
        "fps_dummy": head["dummy"]["fps"],
        "env_overhead": overhead,
        "env_overhead_all": [r["env_overhead"] for r in reps],
        "env_overhead_same_train": same_med,
        "env_overhead_same_train_all": [r["env_overhead_same_train"] for r in reps],
        "env_overhead_vs_all_zero_dummy": zeros_overhead,
        "all_zero_dummy": zeros,
        "env_share_of_wall": head["ours"]["env_share"],
        "env_overhead_target": 0.25,
        "meets_target": bool(overhead < 0.25),
        "runs": {"matched_epochs": reps, "paper_target_kl": paper_pair},
        "env_stage": cur.phases[0].name,
        "obs_dim": int(ours_env.observation_space.shape[0]),
        "n_envs": cfg.n_envs,
        "torch_threads": params.training.torch_threads,
        "params_hash": params.hash(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(),
                    "load_avg_1m_at_end": os.getloadavg()[0]},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    common.atomic_write_json(args.out, result)
    print(f"env overhead = 1 - fps_ours / fps_dummy = {overhead:.1%}, median of {args.repeats} "
          f"(target < 25%); with train() at the dummy's time {same_med:.1%} -> {args.out}")


if __name__ == "__main__":
    main()
