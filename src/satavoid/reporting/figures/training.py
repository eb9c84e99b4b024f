"""Training figure: training reward and validation success rate against environment steps,
with the curriculum stages."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.ticker import EngFormatter

from satavoid.reporting.tables import display_name

from .common import FigureContext, color, placeholder


def _read_csv(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    try:
        df = pd.read_csv(path)
    except Exception:
        return None
    return df if not df.empty else None


def draw_training_curves(ctx: FigureContext) -> plt.Figure:
    algos = ("ppo", "dqn")
    logs = {a: (_read_csv(ctx.models_dir / a / "progress.csv"),
                _read_csv(ctx.models_dir / a / "validation.csv")) for a in algos}
    stages = ctx.params.training.curriculum
    bounds = np.cumsum([s.steps for s in stages])
    starts = np.concatenate([[0], bounds[:-1]])
    fig, axes = plt.subplots(2, 2, figsize=(14, 8.5))
    for col, algo in enumerate(algos):
        prog, val = logs[algo]
        name = display_name(algo)
        ep_steps = ctx.params.training_episode_steps(algo)  # may be shorter than validation's
        for row, (df, ycol, ylabel, title, scale) in enumerate((
                (prog, "ep_rew_mean", "mean episode reward (training coefficients)",
                 f"{name}: training reward (per rollout, {ep_steps}-step episodes)", 1.0),
                (val, "success_rate", "validation success rate (%)",
                 f"{name}: validation success rate (deterministic, "
                 f"{ctx.params.env.max_steps}-step episodes)", 100.0))):
            ax = axes[row][col]
            ax.set_title(title)
            ax.set_xlabel("environment steps")
            ax.set_ylabel(ylabel)
            fname = "progress.csv" if row == 0 else "validation.csv"
            if df is None or "timesteps" not in df or ycol not in df:
                placeholder(ax, f"models/{algo}/{fname} missing\n(no training log yet)")
                ctx.note(f"training_curves: models/{algo}/{fname} missing; placeholder panel.")
                continue
            x = df["timesteps"].to_numpy(float)
            y = df[ycol].to_numpy(float) * scale
            if row == 0:
                ax.plot(x, y, color=color(algo), lw=0.8, alpha=0.45, label="per rollout")
                win = max(3, len(y) // 10) if len(y) >= 6 else 1
                ax.plot(x, pd.Series(y).rolling(win, min_periods=1).mean(), color=color(algo),
                        lw=2, label=f"rolling mean ({win} rollouts)")
                lo, hi = float(np.nanmin(y)), float(np.nanmax(y))
                pad = 0.05 * (hi - lo) if hi > lo else 1.0
                ax.set_ylim(lo - pad, hi + 2.5 * pad)  # headroom for the stage names
            else:
                ax.plot(x, y, color=color(algo), lw=1.8, marker="o", markersize=3,
                        label="validation")
                ax.set_ylim(-3, 112)
                ax.set_yticks(range(0, 101, 20))
            xmax = float(np.nanmax(x)) if len(x) else 0.0
            first = True
            for s, start in zip(stages, starts):
                if start > xmax:
                    break
                if start > 0:
                    ax.axvline(start, color="0.35", ls="--", lw=1,
                               label="curriculum stage boundary" if first else None)
                    first = False
                ax.text(start + 0.01 * max(xmax, 1), 0.98, s.name, ha="left", va="top",
                        transform=ax.get_xaxis_transform(), fontsize=8.5, color="0.3")
            ax.set_xlim(0, xmax * 1.01 if xmax > 0 else None)
            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.legend(loc="lower right", fontsize=8.5)
    fig.suptitle("Training curves with the curriculum stages (" + ", ".join(
        f"{s.name} {s.steps:,}" for s in stages) + " steps)", fontsize=13)
    fig.tight_layout()
    return fig
