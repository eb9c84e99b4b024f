"""Training of the operational profile's learned controllers (docs/operational.md,
"Learned controllers"): SB3 PPO or DQN on `decision.DecisionVecEnv`, one file per run.

`train(params, algo, out_dir)` writes, into a temporary folder swapped in whole:
- model.zip: the SB3 zip plus `satavoid.json` (`SPEC_FILE`): the algorithm, the params hash,
  the observation features and every params key that shapes what the policy sees or what
  its output does (`spec_keys`); `load_policy` checks them against the params in use and
  raises `ModelSpecError` naming each key that differs;
- progress.csv: timesteps, mean episode return and length per logging interval;
- validation.csv (with `operational.learned.<algo>.select_every_steps`): every validated
  checkpoint's metrics on the validation events and which one model.zip is
  (`satavoid.operational.selection`), and final.zip, the model at the end of training;
  without it model.zip is the final model;
- train.json: steps, seed, the event stream, the params hash, the selected checkpoint.
An MLflow run (stage `train_operational_<algo>`) logs the progress and the model.

The hyperparameters are `operational.learned.<algo>`; the event stream is
`operational.env.seed` (the evaluation uses `operational.seed`), drawn with
`operational.learned.train_nominal_miss_sigma_max` (`training_params`), the model seed
`operational.learned.<algo>.seed` (or `seed=`, the seed study's override).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from satavoid.controllers.model_spec import ModelSpecError, with_spec
from satavoid.fileio import atomic_write_json, replace_path, write_csv
from satavoid.operational.decision import DecisionVecEnv, decode, head_kind
from satavoid.operational.env import env_params, features

ALGOS = ("ppo", "dqn")
SPEC_FILE = "satavoid.json"
SPEC_VERSION = 1
# params keys whose value changes what the policy observes or what its output does
SPEC_KEYS = (
    "operational.env.dv_max_mps", "operational.env.fuel_budget_kg",
    "operational.warning_h", "operational.cdm_interval_h", "operational.box_half_width_deg",
    "operational.hbr_m", "operational.n_threats", "operational.solver_directions",
    "operational.learned.target_log10", "operational.learned.targets_log10",
    "operational.learned.ppo.action",
)


def spec_keys(algo: str) -> tuple[str, ...]:
    """`SPEC_KEYS` and `algo`'s own: its last chance (absent from a model's spec: off)."""
    return SPEC_KEYS + (f"operational.learned.{algo}.last_chance_log10",)


def kind(params, algo: str) -> str:
    """The decision head of `algo` (decision.KINDS): DQN's is discrete, PPO's
    operational.learned.ppo.action."""
    return head_kind(params.operational.learned, algo)


def training_params(params):
    """The params the training env draws its events with: operational.nominal_miss_sigma_max
    replaced by operational.learned.train_nominal_miss_sigma_max (when set)."""
    x = params.operational.learned.train_nominal_miss_sigma_max
    if x is None:
        return params
    op = params.operational.model_copy(update={"nominal_miss_sigma_max": float(x)})
    return params.model_copy(update={"operational": op})


def _check_algo(algo: str) -> None:
    if algo not in ALGOS:
        raise ValueError(f"operational learned controller must be one of {ALGOS}, got {algo!r}")


def model_spec(params, algo: str) -> dict[str, Any]:
    flat = params.flat()
    return {"spec_version": SPEC_VERSION, "algo": f"operational_{algo}",
            "params_hash": params.hash(),
            "features": [f[0] for f in features(env_params(params))],
            "keys": {k: flat[k] for k in spec_keys(algo)}}


def check_spec(path: str | Path, params, algo: str) -> dict[str, Any]:
    """The model's recorded spec; ModelSpecError naming every key that differs from the
    params in use (or a wrong algorithm, or no spec)."""
    import zipfile

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            if SPEC_FILE not in zf.namelist():
                raise ModelSpecError(f"{path} carries no {SPEC_FILE}: it was not written by "
                                     f"`satavoid operational-train {algo}`")
            spec = json.loads(zf.read(SPEC_FILE))
    except (zipfile.BadZipFile, OSError) as exc:
        raise ModelSpecError(f"{path} is not a readable SB3 model zip ({exc})") from None
    if spec.get("algo") != f"operational_{algo}":
        raise ModelSpecError(f"{path} is a {spec.get('algo')!r} model, not operational_{algo}")
    want = model_spec(params, algo)
    diffs = [f"{k}: model trained with {spec['keys'].get(k)!r}, params have {v!r}"
             for k, v in want["keys"].items() if spec["keys"].get(k) != v]
    if spec.get("features") != want["features"]:
        diffs.append("observation features: the model's differ from this code's "
                     "(satavoid.operational.env.features)")
    if diffs:
        raise ModelSpecError(f"{path} was trained with other observation/action settings "
                             "than the params in use:\n  " + "\n  ".join(diffs))
    return spec


def load_policy(path: str | Path, params, algo: str):
    """The SB3 model at `path`, after `check_spec`."""
    from stable_baselines3 import DQN, PPO

    _check_algo(algo)
    check_spec(path, params, algo)
    return {"ppo": PPO, "dqn": DQN}[algo].load(str(path), device="cpu")


def policy_burns(model, algo: str, params, ev, fm=None, on_decision=None) -> np.ndarray:
    """ECI burns (N, K, 3) of the saved policy flying the events `ev` (one
    `scenario.generate` block) deterministically in the decision env's core.
    `on_decision(core)`, if given, sees the core before each decision (a probe's hook: it
    must not change it)."""
    from satavoid.operational.decision import last_chance, least_burn_rtn
    from satavoid.operational.env import OperationalCore

    lc = getattr(params.operational.learned, algo).last_chance_log10
    core = OperationalCore(params, ev.n)
    core.load(np.arange(ev.n), [(ev, i) for i in range(ev.n)])
    for _ in range(core.K):
        if on_decision is not None:
            on_decision(core)
        a, _ = model.predict(core.observe(), deterministic=True)
        fire, lt = decode(a, kind(params, algo), params.operational.learned)
        fire, lt = last_chance(core, fire, lt, lc, params.operational.pc_threshold)
        core.step_burn(least_burn_rtn(core, fire, lt))
    return core.burns.copy()


def make_model(params, algo: str, env, seed: int):
    from stable_baselines3 import DQN, PPO

    c = getattr(params.operational.learned, algo)
    arch = list(c.net_arch)
    if algo == "ppo":
        return PPO("MlpPolicy", env, learning_rate=c.learning_rate,
                   n_steps=c.rollout_episodes * env.core.K, batch_size=c.batch_size,
                   n_epochs=c.n_epochs, gamma=c.gamma, gae_lambda=c.gae_lambda,
                   clip_range=c.clip_range, ent_coef=c.ent_coef, vf_coef=c.vf_coef,
                   max_grad_norm=c.max_grad_norm,
                   policy_kwargs={"net_arch": {"pi": arch, "vf": arch}}, seed=seed,
                   device="cpu", verbose=0)
    return DQN("MlpPolicy", env, **dqn_kwargs(params, seed))


def dqn_kwargs(params, seed: int) -> dict[str, Any]:
    """SB3 DQN's keyword arguments from operational.learned.dqn (also a probe's, for a
    DQN variant with the same hyperparameters: docs/probes/qrdqn.py)."""
    c = params.operational.learned.dqn
    return dict(learning_rate=c.learning_rate, buffer_size=c.buffer_size,
                learning_starts=c.learning_starts, batch_size=c.batch_size, gamma=c.gamma,
                train_freq=c.train_freq, gradient_steps=c.gradient_steps,
                target_update_interval=c.target_update_interval,
                exploration_fraction=c.exploration_fraction,
                exploration_final_eps=c.exploration_final_eps, max_grad_norm=c.max_grad_norm,
                policy_kwargs={"net_arch": list(c.net_arch)}, seed=seed, device="cpu",
                verbose=0)


def _zip_bytes(model) -> bytes:
    """The SB3 zip of `model` as bytes (model.save into memory)."""
    import io

    buf = io.BytesIO()
    model.save(buf)
    return buf.getvalue()


def train(params, algo: str, out_dir: str | Path, *, seed: int | None = None,
          log_mlflow: bool = True, progress: bool = True) -> dict[str, Any]:
    """Train `algo` on the operational decision env; outputs as the module docstring says."""
    from stable_baselines3.common.callbacks import BaseCallback

    from satavoid.determinism import deterministic_torch
    from satavoid.fileio import atomic_write_bytes

    _check_algo(algo)
    c = getattr(params.operational.learned, algo)
    seed = int(c.seed if seed is None else seed)
    deterministic_torch(params.training.torch_threads)
    env = DecisionVecEnv(training_params(params), c.n_envs, kind(params, algo), algo=algo)
    env.seed(params.operational.env.seed)
    model = make_model(params, algo, env, seed)
    rows: list[dict] = []
    every = c.select_every_steps
    validator = None
    if every is not None:
        from satavoid.operational.selection import Validator

        validator = Validator(params, algo)
    val_rows: list[dict] = []
    best: dict[str, Any] = {}

    def validate() -> None:
        from satavoid.operational.selection import rank_key

        tv = time.perf_counter()
        row = validator(model, model.num_timesteps)
        val_rows.append(row)
        if not best or rank_key(row) > rank_key(best["row"]):
            best.update(row=row, zip=_zip_bytes(model))
        print(f"operational {algo} seed {seed}: validation at {row['timesteps']} steps "
              f"({time.perf_counter() - tv:.0f} s): mean pc_final {row['pc_final_mean']:.3g} "
              f"(rule {validator.rule_flat['pc_final_mean']:.3g}), missed "
              f"{100 * row['missed_rate']:.2f} %, unnecessary "
              f"{100 * row['unnecessary_rate']:.2f} %, delta-v / rule "
              f"{row['dv_ratio_to_rule']:.3f}, pass {row['pass']}", flush=True)
        if log_mlflow:
            import mlflow

            mlflow.log_metrics({f"validation/{k}": float(row[k]) for k in
                                ("pc_final_mean", "missed_rate", "unnecessary_rate",
                                 "dv_ratio_to_rule")}, step=row["timesteps"])

    class Progress(BaseCallback):
        def __init__(self, bar):
            super().__init__()
            self.bar, self.ret, self.last = bar, [], 0
            self.next_check = every

        def _on_step(self) -> bool:
            # at or past total_timesteps (inside SB3's last rollout) the final model, one
            # update later, is validated after learn() instead
            if (self.next_check is not None and self.num_timesteps >= self.next_check
                    and self.num_timesteps < c.total_timesteps):
                validate()
                while self.next_check <= self.num_timesteps:
                    self.next_check += every
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.ret.append(info["episode"]["r"])
            n = self.num_timesteps
            if self.bar is not None:
                self.bar.update(n - self.bar.n)
            if n - self.last >= c.log_every_steps and self.ret:
                rows.append({"timesteps": n, "ep_rew_mean": float(np.mean(self.ret)),
                             "episodes": len(self.ret)})
                self.ret, self.last = [], n
                if log_mlflow:
                    import mlflow

                    mlflow.log_metric("ep_rew_mean", rows[-1]["ep_rew_mean"], step=n)
            return True

    out = Path(out_dir)
    tmp = out.with_name(f".{out.name}.tmp")
    from satavoid.fileio import remove_path

    remove_path(tmp)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()

    def run() -> None:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=c.total_timesteps, desc=f"operational {algo} seed {seed}",
                       unit="step", mininterval=2.0)
        try:
            model.learn(c.total_timesteps, callback=Progress(bar))
        finally:
            if bar is not None:
                bar.close()

    import contextlib

    if log_mlflow:
        import mlflow

        from satavoid.tracking import start_run

        ctx = start_run(params, f"train_operational_{algo}")
    else:
        ctx = contextlib.nullcontext()
    with ctx:
        run()
        if validator is not None and (not val_rows
                                      or val_rows[-1]["timesteps"] != model.num_timesteps):
            validate()  # the final model is always a candidate
        wall = time.perf_counter() - t0
        if validator is None:
            chosen = _zip_bytes(model)
        else:
            from satavoid.operational.selection import COLUMNS

            chosen = best["zip"]
            atomic_write_bytes(tmp / "final.zip", with_spec(_zip_bytes(model),
                                                            model_spec(params, algo)))
            for r in val_rows:
                r["selected"] = r is best["row"]
            write_csv(tmp / "validation.csv", COLUMNS, val_rows)
        atomic_write_bytes(tmp / "model.zip", with_spec(chosen, model_spec(params, algo)))
        write_csv(tmp / "progress.csv", ("timesteps", "ep_rew_mean", "episodes"), rows)
        info = {"algo": algo, "seed": seed, "timesteps": int(model.num_timesteps),
                "event_stream": int(params.operational.env.seed),
                "train_nominal_miss_sigma_max":
                    training_params(params).operational.nominal_miss_sigma_max,
                "params_hash": params.hash(), "n_envs": c.n_envs}
        if validator is not None:
            learned = params.operational.learned
            info.update(selected_timesteps=best["row"]["timesteps"],
                        selected_passes_on_validation=bool(best["row"]["pass"]),
                        validation_stream=int(learned.validation_seed),
                        validation_events=int(learned.validation_events))
        atomic_write_json(tmp / "train.json", info)  # no wall time: reproducible bytes
        replace_path(tmp, out)
        if log_mlflow:
            mlflow.log_params({"operational_seed": seed})
            mlflow.log_metric("train_wall_s", wall)
            mlflow.log_artifact(str(out / "model.zip"), artifact_path=f"operational_{algo}")
    info["wall_s"] = round(wall, 1)
    return info
