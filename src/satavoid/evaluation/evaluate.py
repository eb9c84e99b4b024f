"""Stage evaluate: every controller on the same eval blueprints; metrics, episodes, telemetry.

Outputs are written to temporary paths and swapped in only when every controller finished,
so a failed or interrupted run leaves no partial output behind.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd

from satavoid.config import Params
from satavoid.evaluation.metrics import headline_metrics, metrics_from_episodes, write_metrics
from satavoid.evaluation.risk_eval import pc_initial, threat_encounters, write_cdms
from satavoid.evaluation.runner import run_controller
from satavoid.evaluation.telemetry import TelemetryWriter
from satavoid.fileio import atomic_write_text, fix_modes, remove_path, remove_stale, replace_path
from satavoid.scenario.store import load_split
from satavoid.tracking import (
    EVAL_RUN_FILE,
    check_tracking,
    log_metrics_flat,
    start_run,
    tracking_uri,
)

LEARNED = ("ppo", "dqn")


def resolve_controllers(params: Params, models_dir: str | Path) -> tuple[list, list[str]]:
    """Controllers to run, and notices for the ones skipped (missing models)."""
    from satavoid.controllers import make_controller

    ctrls, notices = [], []
    for name in params.evaluation.controllers:
        path = None
        if name in LEARNED:
            path = Path(models_dir) / name / "model.zip"
            if not path.exists():
                msg = (f"no {name} model at {path} (produced by `dvc repro train_{name}`)")
                if params.evaluation.require_models:
                    raise FileNotFoundError(
                        f"{msg}; to evaluate without it, drop {name!r} from "
                        "evaluation.controllers or set evaluation.require_models: false")
                notices.append(f"skipped {name}: {msg}")
                continue
        ctrls.append(make_controller(name, params, model_path=path))
    return ctrls, notices


def run(
    params: Params,
    blueprint_dir: str | Path | None = None,
    models_dir: str | Path | None = None,
    metrics_path: str | Path = "reports/metrics.json",
    headline_path: str | Path = "reports/headline.json",
    episodes_path: str | Path = "data/eval/episodes.parquet",
    telemetry_dir: str | Path = "data/telemetry",
    cdm_dir: str | Path | None = None,
    log_mlflow: bool = True,
    progress: bool = True,
) -> dict:
    ev = params.evaluation
    metrics_path, episodes_path, telemetry_dir, headline_path = (
        params.path(metrics_path), params.path(episodes_path), params.path(telemetry_dir),
        params.path(headline_path))
    cdm_dir = params.path(cdm_dir if cdm_dir is not None else params.risk.cdm.out_dir)
    run_file = params.path(EVAL_RUN_FILE)
    # the previous run's pointer goes first: a report must never attach to an old run
    run_file.unlink(missing_ok=True)
    if log_mlflow:
        check_tracking(params)  # before any output changes, within tracking.timeout_s
    remove_stale(metrics_path, episodes_path, telemetry_dir, run_file, cdm_dir, headline_path)
    bps = load_split(params, "eval", blueprint_dir, limit=ev.episodes)
    if not bps:
        raise ValueError("the eval split is empty")
    ctrls, notices = resolve_controllers(params, params.path(models_dir or ev.models_dir))
    for n in notices:
        print(f"NOTICE: {n}")
    if not ctrls:
        raise ValueError("no controller to evaluate (evaluation.controllers)")

    from satavoid.evaluation.bound import dv_bounds

    t0 = time.perf_counter()
    bounds = np.asarray(dv_bounds(params, bps), dtype=float)
    print(f"dv bounds for {len(bps)} episodes in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    encounters = threat_encounters(params, bps)
    pc0 = pc_initial(encounters, len(bps))
    print(f"{len(encounters)} threat conjunctions, no-action Pc in "
          f"{time.perf_counter() - t0:.1f} s")

    tel_tmp = telemetry_dir.with_name(telemetry_dir.name + ".tmp")
    shutil.rmtree(tel_tmp, ignore_errors=True)
    frames, timings = [], {}
    for ctrl in ctrls:
        writer = TelemetryWriter(tel_tmp, ctrl.name, ev.row_group_rows) if ev.telemetry else None
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(bps), desc=f"evaluate[{ctrl.name}]", unit="ep")
        t0 = time.perf_counter()
        try:
            df = run_controller(params, ctrl, bps, batch_size=ev.batch_size, telemetry=writer,
                                dv_bounds=bounds, pc_initial=pc0, progress=bar)
        finally:
            if writer is not None:
                writer.close()
            if bar is not None:
                bar.close()
        timings[ctrl.name] = time.perf_counter() - t0
        frames.append(df)
    episodes = pd.concat(frames, ignore_index=True)
    metrics = metrics_from_episodes(episodes)

    ep_tmp = episodes_path.with_name(episodes_path.name + ".tmp")
    ep_tmp.parent.mkdir(parents=True, exist_ok=True)
    episodes.to_parquet(ep_tmp, index=False, compression="zstd")
    met_tmp = metrics_path.with_name(metrics_path.name + ".tmp2")
    write_metrics(metrics, met_tmp)
    head_tmp = headline_path.with_name(headline_path.name + ".tmp2")
    write_metrics(headline_metrics(metrics, params.profile), head_tmp)
    if ev.telemetry:
        fix_modes(tel_tmp)
        replace_path(tel_tmp, telemetry_dir)
    else:
        remove_path(telemetry_dir)  # no telemetry of another run left beside these metrics
    fix_modes(ep_tmp)
    replace_path(ep_tmp, episodes_path)
    if params.risk.cdm.write:
        n_cdm = len(write_cdms(params, bps, encounters, cdm_dir))
        print(f"{n_cdm} CDMs ({', '.join(params.risk.cdm.formats)}) -> {cdm_dir}")
    else:
        remove_path(cdm_dir)
        cdm_dir.mkdir(parents=True)  # the DVC out exists, empty: risk.cdm.write is false
    replace_path(met_tmp, metrics_path)
    replace_path(head_tmp, headline_path)
    for name, secs in timings.items():
        m = metrics[name]
        print(f"{name:>11}: success {m['success_rate']:.3f}  collisions {m['collisions']:4d}  "
              f"dv {m['avg_delta_v_mps']:.3f} m/s  eff {m['dv_efficiency']}  ({secs:.1f} s)")
    if log_mlflow:
        _log_mlflow(params, metrics, metrics_path, notices, timings, run_file, ctrls,
                    blueprint_dir)
    return metrics


def _log_mlflow(params, metrics, metrics_path: Path, notices, timings, run_file: Path,
                ctrls=(), blueprint_dir=None) -> None:
    try:
        import mlflow

        with start_run(params, stage="evaluate") as run:
            log_metrics_flat(metrics)
            log_metrics_flat({k: {"eval_seconds": v} for k, v in timings.items()})
            mlflow.log_artifact(str(metrics_path))
            from satavoid.mlflow_models import log_blueprint_datasets, register_evaluated_policies

            log_blueprint_datasets(params, blueprint_dir, splits=["eval"],
                                   episodes_used={"eval": params.evaluation.episodes})
            try:  # the registry must not lose the evaluation run nor its pointer file
                register_evaluated_policies(params, ctrls, metrics)
            except Exception as exc:  # noqa: BLE001
                mlflow.set_tag("registry_error", str(exc)[:5000])
                print(f"WARNING: model registration failed ({exc})")
            if notices:
                mlflow.set_tag("notices", "; ".join(notices)[:5000])
            info = {"run_id": run.info.run_id, "tracking_uri": tracking_uri(params)}
        atomic_write_text(run_file, json.dumps(info, indent=2) + "\n")
    except Exception as exc:  # tracking must never lose the evaluation itself
        print(f"WARNING: MLflow logging failed ({exc}); results are on disk")
