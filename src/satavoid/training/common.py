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

The pieces live in their own modules: `seeding`, `curriculum`, `validation`, `callbacks`
(MLflow sink, curriculum / progress / validation / checkpoint callbacks), `resume`
(checkpoint state); this module is the driver and re-exports their public names.
"""

from __future__ import annotations

import os
import pickle
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from satavoid.config import Params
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
from satavoid.training.callbacks import (  # noqa: F401 (re-exported: the public names)
    PROGRESS_COLUMNS,
    BarCallback,
    CheckpointCallback,
    CurriculumCallback,
    MetricSink,
    ProgressCallback,
    ValidationCallback,
)
from satavoid.training.curriculum import Curriculum, Phase  # noqa: F401
from satavoid.training.resume import (  # noqa: F401
    LATEST,
    atomic_save_model,
    find_checkpoint,
    load_replay_buffer,
    restore_rng_state,
    restore_vecenv_state,
    rng_state,
    save_replay_buffer,
    vecenv_state,
)
from satavoid.training.seeding import env_seed, seed_everything, training_env_params  # noqa: F401
from satavoid.training.validation import (  # noqa: F401
    VALIDATION_COLUMNS,
    Validator,
    validation_blueprints,
)

OUT_FILES = ("model.zip", "selected.json", "final.zip", "best.zip", "progress.csv",
             "validation.csv")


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
                callback=CallbackList([cur_cb, prog_cb, val_cb, ckpt_cb, *callbacks]
                                      + ([BarCallback(total, algo, cur_cb, val_cb)]
                                         if verbose else [])),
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
        from satavoid.mlflow_models import log_blueprint_datasets, log_policy_model

        log_policy_model(stage_dir / "model.zip", params, algo)  # pyfunc "policy" + its head
        # training draws its episodes from per-env streams; validation uses the split's own
        log_blueprint_datasets(params, splits=["validation"], required=False,
                               episodes_used={"validation": tr.validation_episodes})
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
