"""Shared training machinery of the learned controllers (stages train_ppo, train_dqn).

`run_training(spec, params, ...)` drives one stable-baselines3 run over `SatAvoidVecEnv`
(the batched equivalent of the paper's DummyVecEnv) and writes models/<algo>/ per
docs/contracts.md. The pieces, each usable on its own:

Seeding (`seed_everything`): python, numpy and torch seeded from the algorithm's seed,
  torch.set_num_threads(training.torch_threads), torch.use_deterministic_algorithms(True).
  SB3 gets `seed=` too; its set_random_seed() also calls env.seed(), so the env is re-seeded
  afterwards with training.env_seed (None: scenario.train.seed): env rank i draws its
  episodes from the stream (env seed, i). Same params + same code = the same weights.

Curriculum (`Curriculum`, `CurriculumCallback`): training.curriculum is enforced by step
  count. Stage k covers timesteps [start_k, start_k + steps_k) with start_0 = 0; the switch
  happens right after the env step that reaches the boundary and applies to the episodes
  reset from then on (episodes under way finish as drawn). The LAST stage runs on to the
  end of training whatever its own `steps`: when the stages sum to less than the budget it
  is extended; a stage that would start at or after the budget is refused when the params
  load (PPO's budget is also rounded up to whole rollouts, n_steps * n_envs). An empty list
  means no curriculum: one stage named after the env's default stage ("train") with the
  scenario's own values.

Validation (`Validator`, `ValidationCallback`): every training.eval_every_steps, the first
  training.validation_episodes blueprints of the validation split (built once and cached)
  run batched on one BatchedCore with the EVAL reward set; the policy acts with
  model.predict(observe(core), deterministic=True) (DQN through its action table). Metrics:
  success_rate (no collision, the paper's sense), avg_delta_v_mps, avg_reward. The model is
  validated once more at the end of training if the last periodic validation was earlier.
  The best checkpoint is the highest success rate, ties broken by the lower delta-v (then the
  earlier one); the final checkpoint is the model at the end of training.

Tracking (`MetricSink`, `ProgressCallback`): the run is an MLflow run
  (satavoid.tracking.start_run, stage train_<algo>). Time series, step = timesteps:
  train/ep_rew_mean, train/collision_rate, train/dv_mean_mps, train/episodes (episodes that
  ended since the previous row; from the infos' "episode", "collided", "delta_v_cum_mps"),
  curriculum/stage_index, the SB3 losses (every train/* value of model.logger, after each
  train call; DQN: at most once per log_every_steps), rollout/exploration_rate (DQN), val/*.
  Rows: PPO one per rollout, DQN one per dqn.log_every_steps (progress.csv). Artifacts:
  model.zip, selected.json, progress.csv, validation.csv and the resolved config
  (config/params.yaml, config/params.json).

Resume (`CheckpointCallback`, `find_checkpoint`): every training.checkpoint_every_steps (at
  the first rollout start past the mark, i.e. right after a train call) the model zip, the
  VecEnv's counters and the episodes under way (the core's state), the python / numpy / torch
  / action-space RNG states, the callbacks' state (curriculum position, next validation, best
  so far, progress rows), the MLflow history and the best checkpoint go to
  <training.cache_dir>/<algo>/ckpt-<timesteps>/; DQN adds its replay buffer (the filled part,
  as .npy). `latest.json` (written last, atomically) names the checkpoint and the params hash.
  A later run with the same params hash resumes from it and reproduces the uninterrupted
  run exactly; another hash starts fresh. The resumed run is a new MLflow run (tag
  resumed_from_run_id) into which the earlier part's time series are re-logged. A completed
  run deletes its checkpoints (and the working directory when nothing else is left in it;
  TensorBoard logs, when on, are kept in <work dir>/tensorboard/). Exact resumption assumes
  the same code, torch_threads and machine, like every other reproducibility claim here.

Outputs are written only when training completes, into a temporary folder beside
models/<algo>/ that replaces it as a whole once the model, the CSVs and the MLflow artifacts
are all written: models/<algo>/ never mixes two runs nor holds a half-written model.zip, and a
run that fails (tracking store unusable, checked first with a time limit; interrupted;
crashed) leaves the previous model in place. Each zip carries its observation/action spec
(satavoid.controllers.model_spec), checked whenever the model is loaded for evaluation.
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import random
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from satavoid.config import CurriculumStage, Params
from satavoid.controllers.learned import action_head, policy_actions
from satavoid.determinism import deterministic_torch
from satavoid.env.core import COLLISION, BatchedCore
from satavoid.env.observation import observe
from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.fileio import (
    atomic_copy,
    atomic_write_bytes,
    atomic_write_json,
    remove_path,
    remove_stale,
    replace_path,
    write_csv,
)
from satavoid.scenario.generator import ScenarioGenerator, Stage

PROGRESS_COLUMNS = ("timesteps", "stage", "ep_rew_mean", "collision_rate", "dv_mean_mps")
VALIDATION_COLUMNS = ("timesteps", "stage", "success_rate", "avg_delta_v_mps", "avg_reward")
OUT_FILES = ("model.zip", "selected.json", "final.zip", "best.zip", "progress.csv",
             "validation.csv")
LATEST = "latest.json"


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


def atomic_save_model(model, path: str | Path) -> None:
    """model.save into memory, then one atomic write: readers see the old file or the new."""
    buf = io.BytesIO()
    model.save(buf)
    atomic_write_bytes(path, buf.getvalue())


def _mean(x: Sequence[float]) -> float:
    return float(np.mean(x)) if len(x) else math.nan


# --------------------------------------------------------------------------- curriculum
@dataclass(frozen=True)
class Phase:
    index: int
    name: str
    start: int
    end: int | None  # None: on to the end of training
    stage: Stage | None  # None: the scenario's own values (no curriculum)


class Curriculum:
    """training.curriculum as a schedule by step count (see the module docstring)."""

    def __init__(self, stages: Sequence[CurriculumStage], default_name: str = "train"):
        phases: list[Phase] = []
        start = 0
        for i, st in enumerate(stages):
            last = i == len(stages) - 1
            phases.append(Phase(
                index=i, name=st.name, start=start, end=None if last else start + st.steps,
                stage=Stage(name=st.name, collision_probability=st.collision_probability,
                            debris_radius_m=st.debris_radius_m),
            ))
            start += st.steps
        if not phases:
            phases.append(Phase(index=0, name=default_name, start=0, end=None, stage=None))
        self.phases = tuple(phases)

    def index_at(self, timesteps: int) -> int:
        for ph in reversed(self.phases):
            if timesteps >= ph.start:
                return ph.index
        return 0

    def phase_at(self, timesteps: int) -> Phase:
        return self.phases[self.index_at(timesteps)]


# --------------------------------------------------------------------------- MLflow
class MetricSink:
    """MLflow time series (step = timesteps), remembered so a resumed run can re-log them."""

    def __init__(self) -> None:
        self.history: list[tuple[int, dict[str, float]]] = []

    def log(self, step: int, metrics: dict[str, Any]) -> None:
        import mlflow

        clean = {}
        for k, v in metrics.items():
            try:
                f = float(v)
            except (TypeError, ValueError):
                continue
            if math.isfinite(f):
                clean[k] = f
        if not clean:
            return
        self.history.append((int(step), clean))
        mlflow.log_metrics(clean, step=int(step))

    def replay(self) -> None:
        """Log the remembered history into the active run (after a resume)."""
        import mlflow
        from mlflow.entities import Metric

        run = mlflow.active_run()
        if run is None or not self.history:
            return
        now = int(time.time() * 1000)
        metrics = [Metric(k, v, now, step) for step, m in self.history for k, v in m.items()]
        client = mlflow.MlflowClient()
        for i in range(0, len(metrics), 1000):
            client.log_batch(run.info.run_id, metrics=metrics[i:i + 1000])


# --------------------------------------------------------------------------- validation
_BLUEPRINTS: dict[tuple[str, int], list] = {}


def validation_blueprints(params: Params, episodes: int) -> list:
    """The first `episodes` blueprints of the validation split (cached per params)."""
    key = (params.hash(), int(episodes))
    if key not in _BLUEPRINTS:
        _BLUEPRINTS[key] = ScenarioGenerator(params).build_split("validation", int(episodes))
    return _BLUEPRINTS[key]


class Validator:
    """Deterministic batched validation of a model on the validation split (eval reward)."""

    def __init__(self, params: Params, episodes: int, algo: str):
        self.params = params
        self.blueprints = validation_blueprints(params, episodes)
        self.head = action_head(params, algo)
        self.core = BatchedCore(params, len(self.blueprints), "eval")

    def actions(self, model, obs: np.ndarray) -> np.ndarray:
        return policy_actions(model, self.head, obs)

    def run(self, model) -> dict[str, float]:
        core = self.core
        n = core.B
        core.load(np.arange(n), self.blueprints)
        ret = np.zeros(n)
        for _ in range(self.params.env.max_steps):
            if not core.active.any():
                break
            res = core.step(self.actions(model, observe(core)))
            ret += res.reward  # zero for the episodes already over
        success = core.outcome != COLLISION
        return {
            "success_rate": float(success.mean()),
            "avg_delta_v_mps": float(core.dv_cum.mean()),
            "avg_reward": float(ret.mean()),
            "collisions": int((~success).sum()),
            "episodes": int(n),
        }


def _better(row: dict, best: dict | None) -> bool:
    if best is None:
        return True
    return ((row["success_rate"], -row["avg_delta_v_mps"])
            > (best["success_rate"], -best["avg_delta_v_mps"]))


# --------------------------------------------------------------------------- callbacks
class _StatefulCallback(BaseCallback):
    _state_keys: tuple[str, ...] = ()

    def state_dict(self) -> dict:
        return {k: getattr(self, k) for k in self._state_keys}

    def load_state_dict(self, state: dict) -> None:
        for k in self._state_keys:
            setattr(self, k, state[k])

    def _on_step(self) -> bool:
        return True


class CurriculumCallback(_StatefulCallback):
    """Sets the env's stage from the step count (deterministic; see `Curriculum`)."""

    _state_keys = ("index", "switches")

    def __init__(self, curriculum: Curriculum, env: SatAvoidVecEnv,
                 sink: MetricSink | None = None):
        super().__init__()
        self.curriculum = curriculum
        self.env = env
        self.sink = sink
        self.index = -1
        self.switches: list[dict] = []

    @property
    def phase(self) -> Phase:
        return self.curriculum.phases[max(self.index, 0)]

    def apply(self, timesteps: int) -> None:
        idx = self.curriculum.index_at(timesteps)
        if idx == self.index:
            return
        ph = self.curriculum.phases[idx]
        if ph.stage is not None:
            self.env.set_stage(ph.stage)
        self.index = idx
        self.switches.append({"timesteps": int(timesteps), "index": idx, "name": ph.name})
        if self.sink is not None:
            self.sink.log(timesteps, {"curriculum/stage_index": idx})

    def _on_training_start(self) -> None:
        self.apply(self.model.num_timesteps)

    def _on_step(self) -> bool:
        self.apply(self.model.num_timesteps)
        return True


class ProgressCallback(_StatefulCallback):
    """Episode statistics and SB3 losses -> MLflow and progress.csv rows."""

    _state_keys = ("rows", "window", "next_log", "next_loss", "last_updates")

    def __init__(self, sink: MetricSink, curriculum_cb: CurriculumCallback,
                 log_every: int | None, label: str = "", verbose_print: bool = False):
        super().__init__()
        self.sink = sink
        self.curriculum_cb = curriculum_cb
        self.log_every = log_every  # None: one row per rollout (on-policy)
        self.rows: list[dict] = []
        self.window: dict[str, list] = {"r": [], "collided": [], "dv": []}
        self.next_log = log_every or 0
        self.next_loss = 0
        self.last_updates = 0
        self.label = label
        self.verbose_print = verbose_print
        self._t0 = time.perf_counter()
        self._ts0: int | None = None

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        self._ts0 = self.model.num_timesteps

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            ep = info.get("episode")
            if ep is not None:
                self.window["r"].append(float(ep["r"]))
                self.window["collided"].append(bool(info.get("collided", False)))
                self.window["dv"].append(float(info.get("delta_v_cum_mps", math.nan)))
        if self.log_every and self.model.num_timesteps >= self.next_log:
            self.row()
            while self.next_log <= self.model.num_timesteps:
                self.next_log += self.log_every
        return True

    def _on_rollout_end(self) -> None:
        if self.log_every is None:
            self.row()

    def _on_rollout_start(self) -> None:
        self.losses()

    def _on_training_end(self) -> None:
        self.losses(force=True)
        t = self.model.num_timesteps
        if self.log_every and (not self.rows or self.rows[-1]["timesteps"] < t):
            self.row()

    def losses(self, force: bool = False) -> None:
        n = int(getattr(self.model, "_n_updates", 0))
        if n == self.last_updates:
            return
        t = self.model.num_timesteps
        if self.log_every and not force and t < self.next_loss:
            return
        self.last_updates = n
        if self.log_every:
            self.next_loss = t + self.log_every
        vals = {k: v for k, v in self.model.logger.name_to_value.items()
                if k.startswith("train/")}
        self.sink.log(t, vals)

    def row(self) -> None:
        t = int(self.model.num_timesteps)
        w = self.window
        row = {
            "timesteps": t,
            "stage": self.curriculum_cb.phase.name,
            "ep_rew_mean": _mean(w["r"]),
            "collision_rate": _mean([float(c) for c in w["collided"]]),
            "dv_mean_mps": _mean(w["dv"]),
        }
        self.rows.append(row)
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        extra = {
            "train/ep_rew_mean": row["ep_rew_mean"],
            "train/collision_rate": row["collision_rate"],
            "train/dv_mean_mps": row["dv_mean_mps"],
            "train/episodes": len(w["r"]),
            "curriculum/stage_index": self.curriculum_cb.phase.index,
            "time/fps": (t - (self._ts0 or 0)) / elapsed,
        }
        if hasattr(self.model, "exploration_rate"):
            extra["rollout/exploration_rate"] = self.model.exploration_rate
        self.sink.log(t, extra)
        self.window = {"r": [], "collided": [], "dv": []}


class ValidationCallback(_StatefulCallback):
    """Periodic deterministic validation; keeps the best checkpoint (atomic save)."""

    _state_keys = ("rows", "best", "next_eval")

    def __init__(self, validator: Validator, every: int, best_path: Path, sink: MetricSink,
                 curriculum_cb: CurriculumCallback, label: str = "", verbose_print: bool = True):
        super().__init__()
        self.validator = validator
        self.every = int(every)
        self.best_path = Path(best_path)
        self.sink = sink
        self.curriculum_cb = curriculum_cb
        self.rows: list[dict] = []
        self.best: dict | None = None
        self.next_eval = self.every
        self.label = label
        self.verbose_print = verbose_print
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        t = self.model.num_timesteps
        if t >= self.next_eval:
            while self.next_eval <= t:
                self.next_eval += self.every
            self.evaluate(self.model, t)
        return True

    def evaluate(self, model, timesteps: int) -> dict:
        t0 = time.perf_counter()
        m = self.validator.run(model)
        row = {"timesteps": int(timesteps), "stage": self.curriculum_cb.phase.name,
               "success_rate": m["success_rate"], "avg_delta_v_mps": m["avg_delta_v_mps"],
               "avg_reward": m["avg_reward"]}
        self.rows.append(row)
        metrics = {f"val/{k}": row[k] for k in VALIDATION_COLUMNS[2:]}
        if _better(row, self.best):
            atomic_save_model(model, self.best_path)
            self.best = dict(row)
        metrics["val/best_success_rate"] = self.best["success_rate"]
        metrics["time/validation_s"] = time.perf_counter() - t0
        self.sink.log(timesteps, metrics)
        if self.verbose_print:
            print(f"[{self.label}] t={timesteps} stage={row['stage']} "
                  f"val success={row['success_rate']:.3f} dv={row['avg_delta_v_mps']:.2f} m/s "
                  f"reward={row['avg_reward']:.1f} (best {self.best['success_rate']:.3f} @ "
                  f"{self.best['timesteps']}; {time.perf_counter() - self._t0:.0f} s)",
                  flush=True)
        return row


class CheckpointCallback(_StatefulCallback):
    """Resume checkpoints at the first rollout start past every `every` steps."""

    _state_keys = ("next_ckpt",)

    def __init__(self, save: Callable[[], None], every: int, total: int):
        super().__init__()
        self.save = save
        self.every = int(every)
        self.total = int(total)
        self.next_ckpt = self.every

    def _on_rollout_start(self) -> None:
        t = self.model.num_timesteps
        if t >= self.next_ckpt and t < self.total:
            while self.next_ckpt <= t:
                self.next_ckpt += self.every
            self.save()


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


# --------------------------------------------------------------------------- the driver
@dataclass
class AlgoSpec:
    """What differs between algorithms; everything else is shared."""

    name: str  # "ppo" | "dqn"
    cfg: Any  # PPOConfig | DQNConfig
    make_model: Callable[[Params, Any, str | None], Any]  # (params, env, tensorboard_log)
    load_model: Callable[[Path, Any], Any]  # (zip path, env)
    wrap_env: Callable[[SatAvoidVecEnv], Any] = lambda env: env  # e.g. ActionHeadVecEnv
    log_every: int | None = None  # progress rows; None: one per rollout
    replay_buffer: bool = False  # checkpoint the replay buffer
    tb_log_interval: int = 1  # SB3 log_interval when TensorBoard is on


@dataclass
class TrainResult:
    algo: str
    model: Any
    out_dir: Path
    selected: dict
    progress: list[dict]
    validation: list[dict]
    curriculum_switches: list[dict]
    run_id: str
    timesteps: int
    wall_s: float
    resumed_from: int | None = None
    env: Any = field(default=None, repr=False)


def _clear_work_dir(work_dir: Path) -> None:
    """Remove what run_training put in work_dir (never anything else; TensorBoard logs stay)."""
    if not work_dir.exists():
        return
    for d in [*work_dir.glob("ckpt-*"), *work_dir.glob(".ckpt-*.tmp")]:
        shutil.rmtree(d, ignore_errors=True)
    for name in (LATEST, "best.zip", "final.zip"):
        (work_dir / name).unlink(missing_ok=True)
    for f in work_dir.glob(".*.tmp-*"):
        f.unlink(missing_ok=True)
    try:
        work_dir.rmdir()  # only if now empty
    except OSError:
        pass


def run_training(spec: AlgoSpec, params: Params, out_dir: str | Path | None = None,
                 work_dir: str | Path | None = None, resume: bool = True,
                 callbacks: Sequence[BaseCallback] = (), verbose: bool = True) -> TrainResult:
    import mlflow

    from satavoid.controllers.model_spec import model_spec, with_spec
    from satavoid.tracking import check_tracking, start_run

    t_start = time.perf_counter()
    algo = spec.name
    tr = params.training
    cfg = spec.cfg
    out_dir = params.path(out_dir if out_dir is not None else Path("models") / algo)
    work_dir = params.path(work_dir if work_dir is not None else Path(tr.cache_dir) / algo)
    total = int(cfg.total_timesteps)
    # before anything changes: a tracking store that cannot be used fails here, in
    # tracking.timeout_s, and the previous model stays where it is
    check_tracking(params)
    stage_dir = out_dir.with_name(f".{out_dir.name}.tmp")  # swapped in only on success
    remove_stale(out_dir)

    seed_everything(cfg.seed, tr.torch_threads)
    ckpt = find_checkpoint(work_dir, params, algo) if resume else None
    if ckpt is None:
        _clear_work_dir(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    best_path = work_dir / "best.zip"

    base = SatAvoidVecEnv(training_env_params(params, algo), cfg.n_envs, reward_set="train",
                          split="train", seed=env_seed(params), reward_scale=tr.reward_scale)
    env = spec.wrap_env(base)
    tb = str(work_dir / "tensorboard") if tr.tensorboard else None

    with start_run(params, stage=f"train_{algo}") as run:
        sink = MetricSink()
        state = None
        if ckpt is not None:
            with open(ckpt / "state.pkl", "rb") as fh:
                state = pickle.load(fh)
            model = spec.load_model(ckpt / "model.zip", env)
        else:
            model = spec.make_model(params, env, tb)
        base.seed(env_seed(params))  # SB3's set_random_seed re-seeded the env with its seed

        curriculum = Curriculum(tr.curriculum, default_name=base.stage.name)
        cur_cb = CurriculumCallback(curriculum, base, sink)
        prog_cb = ProgressCallback(sink, cur_cb, spec.log_every, label=algo)
        val_cb = ValidationCallback(Validator(params, tr.validation_episodes, algo),
                                    tr.eval_every_steps, best_path, sink, cur_cb, label=algo,
                                    verbose_print=verbose)
        own = {"curriculum": cur_cb, "progress": prog_cb, "validation": val_cb}

        def save_checkpoint() -> None:
            t = int(model.num_timesteps)
            name = f"ckpt-{t:012d}"
            tmp = work_dir / f".{name}.tmp"
            for d in (tmp, work_dir / name):
                if d.exists():
                    shutil.rmtree(d)
            tmp.mkdir(parents=True)
            model.save(tmp / "model.zip")
            if spec.replay_buffer:
                save_replay_buffer(model.replay_buffer, tmp)
            if best_path.exists():
                shutil.copyfile(best_path, tmp / "best.zip")
            snap = {
                "algo": algo, "params_hash": params.hash(), "timesteps": t,
                "env": vecenv_state(base), "rng": rng_state(model),
                "callbacks": {k: cb.state_dict() for k, cb in own.items()},
                "checkpoint_cb": ckpt_cb.state_dict(),
                "history": sink.history, "mlflow_run_id": run.info.run_id,
            }
            with open(tmp / "state.pkl", "wb") as fh:
                pickle.dump(snap, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, work_dir / name)
            atomic_write_json(work_dir / LATEST, {"dir": name, "algo": algo, "timesteps": t,
                                                  "params_hash": params.hash()})
            for old in work_dir.glob("ckpt-*"):
                if old.name != name:
                    shutil.rmtree(old)
            sink.log(t, {"time/checkpoint_timesteps": t})

        ckpt_cb = CheckpointCallback(save_checkpoint, tr.checkpoint_every_steps, total)

        resumed_from = None
        if state is not None:
            resumed_from = int(state["timesteps"])
            for k, cb in own.items():
                cb.load_state_dict(state["callbacks"][k])
            ckpt_cb.load_state_dict(state["checkpoint_cb"])
            sink.history = list(state["history"])
            sink.replay()
            mlflow.set_tags({"resumed_from_run_id": state["mlflow_run_id"],
                             "resumed_from_timesteps": str(resumed_from)})
            if (ckpt / "best.zip").exists():
                atomic_copy(ckpt / "best.zip", best_path)
            if spec.replay_buffer:
                load_replay_buffer(model.replay_buffer, ckpt)
            restore_vecenv_state(base, state["env"])
            restore_rng_state(model, state["rng"])  # last: nothing may draw after this
            if verbose:
                print(f"[{algo}] resuming from {ckpt} at t={resumed_from}", flush=True)
        else:
            cur_cb.apply(0)  # before learn()'s first env.reset()

        remaining = total - int(model.num_timesteps)
        if remaining > 0:
            model.learn(
                total_timesteps=remaining,
                callback=CallbackList([cur_cb, prog_cb, val_cb, ckpt_cb, *callbacks]),
                log_interval=spec.tb_log_interval if tb else None,
                reset_num_timesteps=state is None,
                progress_bar=False,
            )
        t_final = int(model.num_timesteps)
        final_path = work_dir / "final.zip"
        atomic_save_model(model, final_path)
        if not val_cb.rows or val_cb.rows[-1]["timesteps"] != t_final:
            val_cb.evaluate(model, t_final)
        final_row = val_cb.rows[-1]
        best_row = val_cb.best

        which = tr.use_checkpoint
        chosen = best_row if which == "best" else final_row
        selected = {
            "checkpoint": which,
            "algo": algo,
            "timesteps": chosen["timesteps"],
            "stage": chosen["stage"],
            "success_rate": chosen["success_rate"],
            "avg_delta_v_mps": chosen["avg_delta_v_mps"],
            "avg_reward": chosen["avg_reward"],
            "best": best_row,
            "final": final_row,
            "total_timesteps": t_final,
            "validation_episodes": tr.validation_episodes,
            "params_hash": params.hash(),
        }
        remove_path(stage_dir)
        stage_dir.mkdir(parents=True)
        write_csv(stage_dir / "progress.csv", PROGRESS_COLUMNS, prog_cb.rows)
        write_csv(stage_dir / "validation.csv", VALIDATION_COLUMNS, val_cb.rows)
        mspec = model_spec(params, algo)  # the observation/action spec, inside each zip
        for name, src in (("final.zip", final_path), ("best.zip", best_path)):
            atomic_write_bytes(stage_dir / name, with_spec(src.read_bytes(), mspec))
        atomic_copy(stage_dir / f"{which}.zip", stage_dir / "model.zip")
        atomic_write_json(stage_dir / "selected.json", selected)

        wall = time.perf_counter() - t_start
        summary = {f"selected/{k}": selected[k] for k in VALIDATION_COLUMNS[2:]}
        summary.update({f"final/{k}": final_row[k] for k in VALIDATION_COLUMNS[2:]})
        summary.update({f"best/{k}": best_row[k] for k in VALIDATION_COLUMNS[2:]})
        summary["time/wall_s"] = wall
        sink.log(t_final, summary)
        mlflow.set_tags({"selected_checkpoint": which, "algo": algo})
        mlflow.log_dict(params.model_dump(mode="json"), "config/params.yaml")
        mlflow.log_dict(params.model_dump(mode="json"), "config/params.json")
        for name in ("model.zip", "selected.json", "progress.csv", "validation.csv"):
            mlflow.log_artifact(str(stage_dir / name), artifact_path="model" if
                                name.endswith(".zip") else None)
        run_id = run.info.run_id
        replace_path(stage_dir, out_dir)  # last: the old model stays until all succeeded

    _clear_work_dir(work_dir)
    if verbose:
        print(f"[{algo}] done: {t_final} steps in {wall:.0f} s; {which} checkpoint "
              f"(t={chosen['timesteps']}) success={chosen['success_rate']:.3f} "
              f"dv={chosen['avg_delta_v_mps']:.2f} m/s -> {out_dir / 'model.zip'}", flush=True)
    return TrainResult(algo=algo, model=model, out_dir=out_dir, selected=selected,
                       progress=prog_cb.rows, validation=val_cb.rows,
                       curriculum_switches=cur_cb.switches, run_id=run_id, timesteps=t_final,
                       wall_s=wall, resumed_from=resumed_from, env=base)
