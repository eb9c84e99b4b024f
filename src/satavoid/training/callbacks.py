"""The SB3 callbacks of a training run and its MLflow metric sink (see training.common)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.training.curriculum import Curriculum, Phase
from satavoid.training.resume import atomic_save_model
from satavoid.training.validation import VALIDATION_COLUMNS, Validator, _better

PROGRESS_COLUMNS = ("timesteps", "stage", "ep_rew_mean", "collision_rate", "dv_mean_mps")


def _mean(x: Sequence[float]) -> float:
    return float(np.mean(x)) if len(x) else math.nan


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
            from tqdm import tqdm

            tqdm.write(f"[{self.label}] t={timesteps} stage={row['stage']} "
                       f"val success={row['success_rate']:.3f} "
                       f"dv={row['avg_delta_v_mps']:.2f} m/s reward={row['avg_reward']:.1f} "
                       f"(best {self.best['success_rate']:.3f} @ {self.best['timesteps']}; "
                       f"{time.perf_counter() - self._t0:.0f} s)")
        self.last = row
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


class BarCallback(BaseCallback):
    """A progress bar over the whole training budget: steps, steps/s, ETA, the curriculum
    stage and the last validation (tqdm on stderr; validation lines print above it)."""

    def __init__(self, total: int, label: str, curriculum_cb: CurriculumCallback,
                 validation_cb: ValidationCallback | None = None, mininterval_s: float = 2.0):
        super().__init__()
        self.total = int(total)
        self.label = label
        self.cur = curriculum_cb
        self.val = validation_cb
        self.mininterval_s = float(mininterval_s)
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, initial=int(self.model.num_timesteps),
                        desc=f"train[{self.label}]", unit="step", unit_scale=True,
                        mininterval=self.mininterval_s, dynamic_ncols=True, smoothing=0.05)

    def _on_step(self) -> bool:
        n = int(self.model.num_timesteps) - self.bar.n
        if n > 0:
            self.bar.update(n)
            last = getattr(self.val, "last", None) if self.val is not None else None
            post = {"stage": self.cur.phase.name}
            if last is not None:
                post["val"] = f"{last['success_rate']:.3f}"
            self.bar.set_postfix(post, refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

