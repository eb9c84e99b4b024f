"""Report figures (seaborn on matplotlib's Agg backend), PNG + SVG each.

One module per figure family, each with `draw_<name>(ctx) -> Figure`:
  outcomes       success_collision_rates (every outcome per controller, stacked)
  deltav         cumulative_dv, dv_vs_bound
  distributions  min_distance, reward_dv_kde
  offsets        trajectories (offset from the slot in RTN)
  encounters     avoidance_sample, collision_sample
  pc_risk        risk (Pc of the flown trajectories; placeholder without pc_* columns)
  training       training_curves
  common         Telemetry, FigureContext, save, colours and helpers

Per-step figures read the telemetry dataset one controller at a time and only the columns
they need (never the whole dataset), and aggregate per controller over episodes. Every
figure appends what it had to leave out to `ctx.notes` and never raises for a missing
controller, column or optional input: it draws what it has, or a placeholder saying why.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import seaborn as sns

from satavoid.reporting.tables import display_name, order_controllers

from .common import (
    AGENT_COLOR,
    COLLISION_COLOR,
    COLORS,
    DEBRIS_COLOR,
    HIT_COLOR,
    OUTCOME_COLORS,
    SUCCESS_COLOR,
    THRUST_COLOR,
    FigureContext,
    StepStats,
    Telemetry,
    _held_matrix,
    color,
    placeholder_figure,
    save,
    step_stats,
)
from .deltav import draw_cumulative_dv, draw_dv_vs_bound
from .distributions import draw_min_distance, draw_reward_dv_kde
from .encounters import (
    ENCOUNTER_COLS,
    draw_avoidance_sample,
    draw_collision_sample,
    pick_avoidance_episode,
    pick_collision_episode,
)
from .offsets import draw_trajectories
from .outcomes import draw_success_collision_rates
from .pc_risk import PC_ACTION, PC_TARGET, draw_risk
from .training import draw_training_curves

FIGURES = ("success_collision_rates", "cumulative_dv", "min_distance", "reward_dv_kde",
           "trajectories", "avoidance_sample", "collision_sample", "dv_vs_bound", "risk",
           "training_curves")

DRAWERS: dict[str, Callable[[FigureContext], plt.Figure]] = {
    "success_collision_rates": draw_success_collision_rates,
    "cumulative_dv": draw_cumulative_dv,
    "min_distance": draw_min_distance,
    "reward_dv_kde": draw_reward_dv_kde,
    "trajectories": draw_trajectories,
    "avoidance_sample": draw_avoidance_sample,
    "collision_sample": draw_collision_sample,
    "dv_vs_bound": draw_dv_vs_bound,
    "risk": draw_risk,
    "training_curves": draw_training_curves,
}


def render(ctx: FigureContext, name: str) -> list[Path]:
    """Draw one figure and write it (PNG + SVG) under ctx.out_dir."""
    return save(DRAWERS[name](ctx), ctx.out_dir, name, ctx.dpi)


def success_collision_rates(ctx: FigureContext) -> list[Path]:
    return render(ctx, "success_collision_rates")


def cumulative_dv(ctx: FigureContext) -> list[Path]:
    return render(ctx, "cumulative_dv")


def min_distance(ctx: FigureContext) -> list[Path]:
    return render(ctx, "min_distance")


def reward_dv_kde(ctx: FigureContext) -> list[Path]:
    return render(ctx, "reward_dv_kde")


def trajectories(ctx: FigureContext) -> list[Path]:
    return render(ctx, "trajectories")


def avoidance_sample(ctx: FigureContext) -> list[Path]:
    return render(ctx, "avoidance_sample")


def collision_sample(ctx: FigureContext) -> list[Path]:
    return render(ctx, "collision_sample")


def dv_vs_bound(ctx: FigureContext) -> list[Path]:
    return render(ctx, "dv_vs_bound")


def risk(ctx: FigureContext) -> list[Path]:
    return render(ctx, "risk")


def training_curves(ctx: FigureContext) -> list[Path]:
    return render(ctx, "training_curves")


RENDERERS: dict[str, Callable[[FigureContext], list[Path]]] = {
    "success_collision_rates": success_collision_rates,
    "cumulative_dv": cumulative_dv,
    "min_distance": min_distance,
    "reward_dv_kde": reward_dv_kde,
    "trajectories": trajectories,
    "avoidance_sample": avoidance_sample,
    "collision_sample": collision_sample,
    "dv_vs_bound": dv_vs_bound,
    "risk": risk,
    "training_curves": training_curves,
}

CAPTIONS = {
    "success_collision_rates": "Every episode's outcome per controller as stacked shares: "
                               "mission success (no collision, inside the station-keeping "
                               "tolerance, fuel left) at the bottom with its Wilson 95% "
                               "interval, then timeout, fuel depleted and collision; the "
                               "diamond marks the paper's success rate (no collision) with "
                               "its Wilson 95% interval.",
    "cumulative_dv": "Mean cumulative delta-v over time (log time, symmetric-log delta-v) with "
                     "its interquartile band (episodes that ended early hold their final "
                     "value), and the distribution of the total delta-v per episode; the "
                     "dashed line and grey band are the per-episode delta-v lower bound "
                     "(median and range).",
    "min_distance": "Running minimum distance to any debris over time (mean and interquartile "
                    "band, log scales) with the collision distance r_eff and the safety "
                    "buffer d_safe shaded; with and without DQN as in the paper.",
    "reward_dv_kde": "Joint kernel density of episode reward and delta-v per controller "
                     "(controllers with a degenerate distribution drawn as points).",
    "trajectories": "(a) Distance of the agent from its nominal slot over time, median and "
                    "interquartile band over all evaluation episodes, with the station-keeping "
                    "tolerance (beyond it at the end = timeout); (b) the radial, along-track "
                    "and cross-track offsets of the sample episodes, one panel per controller "
                    "on its own scale.",
    "avoidance_sample": "Avoidance sample: agent, nearest debris, thrust vectors and the "
                        "closest approach in a local frame; separation and thrust over time.",
    "collision_sample": "Collision sample: agent, nearest debris and the collision point in a "
                        "local frame; separation and thrust over time.",
    "dv_vs_bound": "Per-episode delta-v against the scenario's delta-v lower bound (log-log, "
                   "axes fitted to the data), one colour per controller, collisions as "
                   "crosses, with the y = x line (the bound) and 10x / 100x / 1000x lines.",
    "risk": "Collision probability of the flown trajectory (pc_final) per episode against "
            "the delta-v spent, and its cumulative distribution per controller, with the "
            "action threshold Pc = 1e-4 and the target 1e-5 (a placeholder when the "
            "evaluation computed no Pc).",
    "training_curves": "Training reward and validation success rate against environment "
                       "steps, curriculum stage boundaries as vertical lines.",
}


def render_all(ctx: FigureContext, names: Sequence[str] = FIGURES) -> dict[str, list[Path]]:
    """Render every figure; a figure that fails becomes a placeholder and a note."""
    out: dict[str, list[Path]] = {}
    with plt.rc_context():
        sns.set_theme(context="notebook", style="whitegrid")
        for name in names:
            try:
                out[name] = RENDERERS[name](ctx)
            except Exception as err:  # the report must still be written
                plt.close("all")
                ctx.note(f"{name}: rendering failed ({type(err).__name__}: {err}); "
                         "placeholder figure.")
                out[name] = save(placeholder_figure(name.replace("_", " "),
                                                    f"rendering failed:\n{type(err).__name__}"),
                                 ctx.out_dir, name, ctx.dpi)
    return out


__all__ = [
    "AGENT_COLOR", "CAPTIONS", "COLLISION_COLOR", "COLORS", "DEBRIS_COLOR", "DRAWERS",
    "ENCOUNTER_COLS", "FIGURES", "HIT_COLOR", "OUTCOME_COLORS", "PC_ACTION", "PC_TARGET",
    "RENDERERS", "SUCCESS_COLOR", "THRUST_COLOR", "FigureContext", "StepStats", "Telemetry",
    "_held_matrix", "avoidance_sample", "collision_sample", "color", "cumulative_dv",
    "display_name", "dv_vs_bound", "min_distance", "order_controllers",
    "pick_avoidance_episode", "pick_collision_episode", "render", "render_all",
    "reward_dv_kde", "risk", "save", "step_stats", "success_collision_rates",
    "training_curves", "trajectories",
]
