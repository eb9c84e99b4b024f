"""Robustness suite of the paper profile: every controller on variants of the scenario
distribution the agents were trained on (docs/robustness.md).

Each variant of `robustness.variants` is a set of `scenario.*` overrides
(`RobustnessConfig.variant_scenario` validates them against the params' own scenario and
env). Variant k draws `robustness.episodes` blueprints on the fly from seed
`robustness.seed + k` (the same generator as the splits, never stored), and every
controller of `evaluation.controllers` runs on them through the evaluator
(`runner.run_controller`, `metrics.metrics_from_episodes`), with the per-episode delta-v
bound and the no-action Pc as in the evaluate stage. ppo / dqn without a model follow
`evaluation.require_models` (`evaluate.resolve_controllers`).

`run(params)` writes, into a temporary folder swapped in whole (default reports/robustness):
- metrics.json: {"info": {...}, "variants": {name: {seed, overrides, ..., "controllers":
  {controller: every metric of `metrics.controller_metrics`}, "acceptance": {...}}}};
- table.md / table.tex (rows: variants, columns: controllers; panels for no collision and
  mission success with their 95 % Wilson intervals, and the mean delta-v; the acceptance
  check beside the no-collision panel) and table.csv (the raw numbers, one row per variant);
- figures/robustness.png and .svg (`reporting.figures.robustness`).
Nothing depends on the wall clock or the host: the same params, code and models give
byte-identical outputs (run times are printed, not written).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

from satavoid.cli import Subcommand, register

DEFAULT_OUT = "reports/robustness"
ACCEPTANCE_RULE = (
    "PPO's no-collision rate (success_rate) at most "
    "robustness.acceptance_tolerance_pp percentage points below the optimal "
    "baseline's, on every variant (reported, not enforced)"
)


# --------------------------------------------------------------------------- variants
def variant_params(params, name: str):
    """`params` with variant `name`'s scenario (validated; ConfigError naming the key)."""
    rb = params.robustness
    sc = rb.variant_scenario(name, params.scenario, params.env)
    return params.model_copy(update={"scenario": sc})


def check_variants(params) -> dict[str, Any]:
    """Every variant's params, validated before any work starts: {name: params}."""
    return {name: variant_params(params, name) for name in params.robustness.variants}


def variant_blueprints(params, name: str, episodes: int | None = None, vparams=None) -> list:
    """The first `episodes` (default robustness.episodes) blueprints of variant `name`:
    episode i is `ScenarioGenerator.draw(seed, i)` with the variant's seed and scenario,
    labelled split = stage = the variant's name; each checked like a stored blueprint."""
    from satavoid.scenario.generator import ScenarioGenerator, episode_duration_s

    vp = vparams if vparams is not None else variant_params(params, name)
    n = params.robustness.episodes if episodes is None else int(episodes)
    seed = params.robustness.variant_seed(name)
    gen = ScenarioGenerator(vp)
    bps = [gen.draw(seed, i, split=name) for i in range(n)]
    horizon = episode_duration_s(vp)
    for bp in bps:
        bp.validate(obs_capacity=vp.env.obs_debris, horizon_s=horizon)
    return bps


def overrides_flat(tree: dict, prefix: str = "") -> dict[str, Any]:
    """The nested overrides as {dotted key: value}."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(overrides_flat(v, key))
        else:
            out[key] = v
    return out


# --------------------------------------------------------------------------- acceptance
def acceptance(controllers: dict[str, dict], tolerance_pp: float) -> dict[str, Any]:
    """PPO's no-collision rate against the optimal baseline's on one variant, from the
    episode counts (no rounding of the rates): gap_pp = optimal - ppo in percentage
    points, passed = gap_pp <= tolerance_pp; passed None when either is not evaluated."""
    out: dict[str, Any] = {
        "tolerance_pp": float(tolerance_pp),
        "ppo_success_rate": None,
        "optimal_success_rate": None,
        "gap_pp": None,
        "passed": None,
    }
    ppo, opt = controllers.get("ppo"), controllers.get("optimal")
    if ppo is not None:
        out["ppo_success_rate"] = ppo["success_rate"]
    if opt is not None:
        out["optimal_success_rate"] = opt["success_rate"]
    if ppo is None or opt is None:
        missing = [k for k, m in (("ppo", ppo), ("optimal", opt)) if m is None]
        out["note"] = f"not evaluated: {', '.join(missing)}"
        return out
    ok_ppo = ppo["episodes"] - ppo["collisions"]
    ok_opt = opt["episodes"] - opt["collisions"]
    gap = 100.0 * (ok_opt / opt["episodes"] - ok_ppo / ppo["episodes"])
    out["gap_pp"] = float(f"{gap:.12g}")
    out["passed"] = bool(gap <= tolerance_pp + 1e-9)
    return out


# --------------------------------------------------------------------------- evaluation
def batch_size(params, vparams) -> int:
    """evaluation.batch_size, shrunk for a variant with more objects than the trained
    scenario so that a chunk holds no more episodes x objects than the evaluate stage's
    (the cores' and the risk tracker's memory grow with both: crowded at 200 episodes in
    one chunk took ~6 GB). Episodes do not depend on the chunking."""
    ev = params.evaluation.batch_size
    budget = ev * params.scenario.n_debris[1]
    return max(1, min(ev, budget // vparams.scenario.n_debris[1]))


def evaluate_variant(
    params, name: str, models_dir: Path, progress: bool = True, vparams=None
) -> tuple[dict, dict, list[str], dict[str, float]]:
    """(info, per-controller metrics, notices, run seconds per controller) of variant
    `name`: its blueprints, bounds and Pc, then every controller through the runner."""
    import numpy as np
    import pandas as pd

    from satavoid.evaluation.bound import dv_bounds
    from satavoid.evaluation.evaluate import resolve_controllers
    from satavoid.evaluation.metrics import metrics_from_episodes
    from satavoid.evaluation.risk_eval import pc_initial, threat_encounters
    from satavoid.evaluation.runner import run_controller

    vp = vparams if vparams is not None else variant_params(params, name)
    bps = variant_blueprints(params, name, vparams=vp)
    bounds = np.asarray(dv_bounds(vp, bps), dtype=float)
    pc0 = pc_initial(threat_encounters(vp, bps), len(bps))
    ctrls, notices = resolve_controllers(vp, models_dir)
    if not ctrls:
        raise ValueError("no controller to evaluate (evaluation.controllers)")
    frames, secs = [], {}
    for ctrl in ctrls:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(bps), desc=f"robustness[{name}:{ctrl.name}]", unit="ep")
        t0 = time.perf_counter()
        try:
            frames.append(
                run_controller(
                    vp,
                    ctrl,
                    bps,
                    batch_size=batch_size(params, vp),
                    dv_bounds=bounds,
                    pc_initial=pc0,
                    progress=bar,
                )
            )
        finally:
            if bar is not None:
                bar.close()
        secs[ctrl.name] = time.perf_counter() - t0
    metrics = metrics_from_episodes(pd.concat(frames, ignore_index=True))
    threats = [len(bp.threat_index) for bp in bps]
    speeds = [float(s) for bp in bps for s in bp.threat_rel_speed_mps]
    variant = params.robustness.variants[name]
    info = {
        "description": variant.description,
        "seed": params.robustness.variant_seed(name),
        "overrides": overrides_flat(variant.overrides),
        "episodes": len(bps),
        "collision_course_episodes": int(sum(1 for t in threats if t)),
        "threats": int(sum(threats)),
        "threats_per_episode": [int(min(threats)), int(max(threats))],
        "objects_per_episode": [
            int(min(bp.n_debris for bp in bps)),
            int(max(bp.n_debris for bp in bps)),
        ],
        "threat_rel_speed_mps": (
            [float(f"{min(speeds):.6g}"), float(f"{max(speeds):.6g}")] if speeds else None
        ),
    }
    return info, metrics, notices, secs


def run(
    params,
    models_dir: str | Path | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Evaluate every variant and write the outputs (module docstring) into `out_dir`
    (default reports/robustness, relative to the params' root). Returns metrics.json's
    content."""
    from satavoid.config import resolve_params
    from satavoid.evaluation.metrics import write_metrics
    from satavoid.fileio import fix_modes, remove_path, remove_stale, replace_path
    from satavoid.reporting.robustness import write_report

    params = resolve_params(params)
    rb = params.robustness
    out = params.path(out_dir if out_dir is not None else DEFAULT_OUT)
    models = params.path(models_dir if models_dir is not None else params.evaluation.models_dir)
    vparams = check_variants(params)  # every variant valid before any work starts
    remove_stale(out)
    t_start = time.perf_counter()
    variants: dict[str, Any] = {}
    printed: set[str] = set()
    for name, vp in vparams.items():
        t0 = time.perf_counter()
        info, metrics, notices, secs = evaluate_variant(params, name, models, progress, vp)
        for n in notices:
            if n not in printed:
                print(f"NOTICE: {n}")
                printed.add(n)
        variants[name] = {
            **info,
            "controllers": metrics,
            "acceptance": acceptance(metrics, rb.acceptance_tolerance_pp),
        }
        times = ", ".join(f"{k} {v:.1f} s" for k, v in secs.items())
        print(
            f"robustness[{name}]: {info['episodes']} episodes in "
            f"{time.perf_counter() - t0:.1f} s ({times})"
        )
    first = next(iter(variants.values()))["controllers"]
    result = {
        "info": {
            "profile": params.profile,
            "episodes_per_variant": rb.episodes,
            "seed": rb.seed,
            "controllers": list(first),
            # listed but not run (a ppo / dqn without its model, evaluation.require_models
            # false); names only: a path would make the file depend on the host
            "skipped_controllers": [c for c in params.evaluation.controllers if c not in first],
            "acceptance": {
                "rule": ACCEPTANCE_RULE,
                "tolerance_pp": rb.acceptance_tolerance_pp,
                "passed_all": _all_passed(variants),
            },
        },
        "variants": variants,
    }
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    remove_path(tmp)
    tmp.mkdir(parents=True)
    try:
        write_metrics(result, tmp / "metrics.json")  # atomic; NaN / inf is an error
        write_report(result, tmp, params.report.dpi)
        fix_modes(tmp)
        replace_path(tmp, out)
    except BaseException:
        remove_path(tmp)
        raise
    from satavoid.reporting.robustness import summary_markdown

    print(summary_markdown(result))
    print(
        json.dumps(
            {
                "variants": len(variants),
                "episodes_per_variant": rb.episodes,
                "total_s": round(time.perf_counter() - t_start, 1),
                "out": str(out),
            }
        )
    )
    return result


def _all_passed(variants: dict[str, Any]) -> bool | None:
    flags = [v["acceptance"]["passed"] for v in variants.values()]
    return None if any(f is None for f in flags) else all(flags)


# --------------------------------------------------------------------------- CLI
def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--out", default=None, metavar="DIR", help=f"output folder (default: {DEFAULT_OUT})"
    )
    ap.add_argument(
        "--models-dir",
        default=None,
        metavar="DIR",
        help="folder of <algo>/model.zip (default: evaluation.models_dir)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")


def cli_run(args: argparse.Namespace) -> int:
    from satavoid.config import load_params

    run(
        load_params(args.params),
        models_dir=args.models_dir,
        out_dir=args.out,
        progress=not args.no_progress,
    )
    return 0


register(
    Subcommand(
        "evaluate-robustness",
        "every controller on variants of the paper "
        "profile (robustness.variants) -> reports/robustness (metrics.json, "
        "table.*, figures/)",
        _options,
        "satavoid.evaluation.robustness:cli_run",
        description="The robustness suite (docs/robustness.md): every controller "
        "of evaluation.controllers on robustness.episodes fresh episodes of each "
        "variant of the scenario distribution, drawn from seed robustness.seed + "
        "the variant's index; metrics.json, table.{md,csv,tex} and "
        "figures/robustness.{png,svg} in --out.",
    )
)
