"""Distribution figures: the running minimum distance over time, and the joint density of
episode reward and delta-v."""

from __future__ import annotations

from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import EngFormatter

from satavoid.reporting.tables import display_name

from .common import (
    FigureContext,
    color,
    danger_zone,
    placeholder_figure,
    plain_log_ticks,
    symlog_axis,
    write_plot_csv,
)


def draw_min_distance(ctx: FigureContext) -> plt.Figure:
    stats = ctx.stats()
    if not stats:
        return placeholder_figure("Minimum distance over time",
                                  "no telemetry: per-step minimum distance unavailable")
    keys = list(stats)
    panels: list[tuple[str, list[str]]]
    if "dqn" in keys and len(keys) > 1:
        panels = [("(a) without DQN", [k for k in keys if k != "dqn"]), ("(b) with DQN", keys)]
    else:
        panels = [("all evaluated controllers" + ("" if "dqn" in keys else " (no DQN evaluated)"),
                   keys)]
    positive = [float(np.nanmin(np.where(s["d_min_episode_m"].q25 > 0,
                                         s["d_min_episode_m"].q25, np.nan)))
                for s in stats.values() if np.any(s["d_min_episode_m"].q25 > 0)]
    floor = 0.3 * min([ctx.r_eff, *positive])
    fig, axes = plt.subplots(1, len(panels), figsize=(7.2 * len(panels), 5.5), sharey=True,
                             squeeze=False)
    rows = []
    t_max = ctx.dt
    for ax, (title, ks) in zip(axes[0], panels):
        zone = danger_zone(ax, ctx.r_eff, ctx.d_safe, floor)
        for key in ks:
            st = stats[key]["d_min_episode_m"]
            t = st.step * ctx.dt
            t_max = max(t_max, float(t[-1]))
            ax.plot(t, np.clip(st.mean, floor, None), color=color(key), lw=2,
                    label=display_name(key))
            ax.fill_between(t, np.clip(st.q25, floor, None), np.clip(st.q75, floor, None),
                            color=color(key), alpha=0.18, lw=0)
            if title != "(a) without DQN":
                rows.append(pd.DataFrame({"step": st.step, "t_s": t, "controller": key,
                                          "d_min_mean_m": st.mean, "d_min_median_m": st.median,
                                          "d_min_q25_m": st.q25, "d_min_q75_m": st.q75}))
        ax.set_yscale("log")
        ax.set_ylim(floor, None)
        # log time: the approach (the first minutes) and the rest of the episode both show
        ax.set_xscale("log")
        ax.set_xlabel(f"time since episode start (s, log; control step = {ctx.dt:g} s)")
        ax.set_title(title)
    for ax in axes[0]:
        ax.set_xlim(ctx.dt, t_max)
        plain_log_ticks(ax.xaxis, ctx.dt, t_max, max_ticks=6)
    plain_log_ticks(axes[0][0].yaxis, *axes[0][0].get_ylim(), max_ticks=8)
    axes[0][0].set_ylabel("running minimum distance to any debris (m, log)")
    handles = [Line2D([], [], color=color(k), lw=2, label=f"{display_name(k)} (mean)")
               for k in keys]
    handles += [Patch(facecolor="0.5", alpha=0.3, label="interquartile range"), *zone]
    fig.suptitle("Running minimum distance to any debris over time, mean and interquartile "
                 "band (ended episodes hold their last value)", fontsize=13)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=min(5, len(handles)), fontsize=9.5,
               bbox_to_anchor=(0.5, 0.0))
    if rows:
        allrows = pd.concat(rows, ignore_index=True)
        write_plot_csv(ctx, "min_distance.csv", allrows)
        for key, g in allrows.groupby("controller", sort=False):
            write_plot_csv(ctx, f"min_distance/{key}.csv", g.drop(columns="controller"))
    return fig


def _kde_ok(x: np.ndarray, y: np.ndarray) -> bool:
    if len(x) < 3 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        return False
    if np.ptp(x) <= 1e-12 * max(1.0, float(np.abs(x).max())) or np.ptp(y) <= 1e-12 * max(
            1.0, float(np.abs(y).max())):
        return False
    try:
        from scipy.stats import gaussian_kde

        gaussian_kde(np.vstack([x, y]))
    except Exception:  # singular covariance (e.g. perfectly collinear), too few points
        return False
    return True


def _kde1_ok(v: np.ndarray) -> bool:
    return len(v) >= 2 and np.ptp(v) > 1e-12 * max(1.0, float(np.abs(v).max()))


def _marginal(axm: plt.Axes, v: np.ndarray, c: Any, vertical: bool, lower: float | None
              ) -> None:
    """1-D KDE scaled to a peak of 1 (so narrow and wide controllers both show); a rug line
    for a constant sample."""
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return
    if _kde1_ok(v):
        from scipy.stats import gaussian_kde

        k = gaussian_kde(v)
        pad = 3 * k.factor * float(np.std(v))
        lo = float(v.min()) - pad
        if lower is not None:
            lo = max(lo, lower)
        grid = np.linspace(lo, float(v.max()) + pad, 256)
        dens = k(grid)
        dens = dens / dens.max()
        if vertical:
            axm.fill_betweenx(grid, 0, dens, color=c, alpha=0.2)
            axm.plot(dens, grid, color=c, lw=1.2)
        else:
            axm.fill_between(grid, 0, dens, color=c, alpha=0.2)
            axm.plot(grid, dens, color=c, lw=1.2)
    else:
        val = float(v[0])
        if vertical:
            axm.axhline(val, color=c, lw=2.5, xmax=1.0)
        else:
            axm.axvline(val, color=c, lw=2.5, ymax=1.0)


def draw_reward_dv_kde(ctx: FigureContext) -> plt.Figure:
    keys = ctx.episode_controllers()
    title = "Reward vs delta-v"
    if not keys:
        return placeholder_figure(title, "no episodes")
    missing = ctx.missing_episode_columns("reward_dv_kde", ["delta_v_mps", "reward"])
    if missing:
        return placeholder_figure(title, "episodes.parquet has no " + ", ".join(missing))
    fig = plt.figure(figsize=(10, 9.5))
    gs = fig.add_gridspec(2, 2, width_ratios=(4.5, 1), height_ratios=(1, 4.5), wspace=0.04,
                          hspace=0.04)
    ax = fig.add_subplot(gs[1, 0])
    axx = fig.add_subplot(gs[0, 0], sharex=ax)
    axy = fig.add_subplot(gs[1, 1], sharey=ax)
    handles = []
    degenerate = []
    for key in keys:
        g = ctx.episodes[ctx.episodes["controller"] == key]
        x = g["delta_v_mps"].to_numpy(float)
        y = g["reward"].to_numpy(float)
        c = color(key)
        clip = ((0.0, None), (None, None))  # no negative delta-v
        if _kde_ok(x, y):
            sns.kdeplot(x=x, y=y, ax=ax, color=c, levels=6, thresh=0.08, linewidths=1.3,
                        clip=clip, warn_singular=False)
            sns.kdeplot(x=x, y=y, ax=ax, color=c, levels=[0.5, 1.0], thresh=0.08, fill=True,
                        alpha=0.15, clip=clip, warn_singular=False)
            handles.append(Line2D([], [], color=c, lw=2, label=f"{display_name(key)} (KDE)"))
        else:
            degenerate.append(display_name(key))
            ax.scatter(x, y, s=30, color=c, alpha=0.85, marker="D", edgecolor="black", lw=0.5,
                       zorder=5)
            handles.append(Line2D([], [], color=c, marker="D", ls="", markeredgecolor="black",
                                  label=f"{display_name(key)} (points: KDE degenerate)"))
        _marginal(axx, x, c, vertical=False, lower=0.0)
        _marginal(axy, y, c, vertical=True, lower=None)
    if degenerate:
        ctx.note("reward_dv_kde: no KDE for " + ", ".join(degenerate) + " (constant delta-v or "
                 "reward, or too few episodes); drawn as points with a rug in the margins.")
    ax.yaxis.set_major_formatter(EngFormatter(sep=""))
    dv = ctx.episodes["delta_v_mps"].to_numpy(float)
    dv = dv[np.isfinite(dv)]
    xmax = float(dv.max()) if len(dv) else 0.0
    if xmax > 0 and np.any(dv > 0):
        # Δv spans decades between controllers (0.2 to 200 m/s): a symmetric-log axis
        symlog_axis(ax, "x", np.quantile(dv[dv > 0], [0.02]))
        ax.set_xlim(0, xmax * 1.3)
        xlabel = "episode Δv (m/s, symmetric log)"
    else:
        ax.set_xlim(left=-1.0)
        xlabel = "episode Δv (m/s)"
    ax.set_xlabel(xlabel)
    ax.set_ylabel("episode reward (evaluation coefficients; M = 10⁶)")
    # below the axes: the contours fill the data area
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.6, -0.09),
              ncol=min(3, len(handles)), fontsize=9, frameon=True)
    axx.set_ylabel("density\n(peak = 1)")
    axy.set_xlabel("density\n(peak = 1)")
    axx.tick_params(labelbottom=False)
    axy.tick_params(labelleft=False)
    axx.set_ylim(0, 1.1)
    axy.set_xlim(0, 1.1)
    axx.set_yticks([])
    axy.set_xticks([])
    axx.set_title("Episode reward vs delta-v: joint KDE per controller (marginals on the edges)")
    return fig
