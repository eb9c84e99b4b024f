"""Delta-v figures: cumulative delta-v over time and per episode, and delta-v against the
per-episode lower bound."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from satavoid.reporting.tables import display_name

from .common import (
    BOUND_COLOR,
    FigureContext,
    bound_per_episode,
    color,
    placeholder,
    placeholder_figure,
    plain_log_ticks,
    symlog_axis,
    write_plot_csv,
)


def _bound_band(ax: plt.Axes, bound: np.ndarray) -> list:
    """The per-episode lower bound as a horizontal band (its range) and line (median)."""
    if not len(bound):
        return []
    lo, med, hi = (float(v) for v in np.quantile(bound, [0.0, 0.5, 1.0]))
    ax.axhspan(lo, hi, color=BOUND_COLOR, alpha=0.10, lw=0, zorder=0)
    ax.axhline(med, color=BOUND_COLOR, lw=1.3, ls="--", zorder=1,
               label=f"Δv lower bound (per episode: median {med:.2f} m/s)")
    return [Line2D([], [], color=BOUND_COLOR, lw=1.3, ls="--",
                   label=f"Δv lower bound per episode\n(median {med:.2f} m/s; band: "
                         f"{lo:.2f}–{hi:.2f})")]


def draw_cumulative_dv(ctx: FigureContext) -> plt.Figure:
    stats = ctx.stats()
    bound = bound_per_episode(ctx)
    if not len(bound) and not ctx.episodes.empty:
        ctx.missing_episode_columns("cumulative_dv", ["dv_bound_mps"])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(15, 6), gridspec_kw={"width_ratios": [1.5, 1]})
    positive = list(bound)
    if stats:
        rows = []
        for key, s in stats.items():
            st = s["dv_cum_mps"]
            t = st.step * ctx.dt
            final = float(st.mean[-1]) if len(st.mean) else 0.0
            label = display_name(key) + (f" ({final:,.2f} m/s at the end)" if final > 0
                                         else " (0 m/s: never thrusts)")
            ax1.plot(t, st.mean, color=color(key), lw=2.2, label=label, zorder=3)
            ax1.fill_between(t, st.q25, st.q75, color=color(key), alpha=0.18, lw=0)
            positive += [v for v in (st.mean[-1], st.q25[-1]) if v > 0]
            rows.append(pd.DataFrame({"step": st.step, "t_s": t, "controller": key,
                                      "dv_mean_mps": st.mean, "dv_q25_mps": st.q25,
                                      "dv_q75_mps": st.q75}))
            write_plot_csv(ctx, f"cumulative_dv/{key}.csv", rows[-1].drop(columns="controller"))
        write_plot_csv(ctx, "cumulative_dv.csv", pd.concat(rows, ignore_index=True))
        extra = _bound_band(ax1, bound)
        handles, labels = ax1.get_legend_handles_labels()
        handles = [h for h, lab in zip(handles, labels) if not lab.startswith("Δv lower")]
        handles += [Patch(facecolor="0.5", alpha=0.3, label="interquartile range"), *extra]
        ax1.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.2), ncol=2,
                   fontsize=9, frameon=True)
        ax1.set_xscale("log")
        t_end = max(len(s["dv_cum_mps"].step) for s in stats.values()) * ctx.dt
        ax1.set_xlim(ctx.dt, t_end)
        plain_log_ticks(ax1.xaxis, ctx.dt, t_end, max_ticks=6)
        top = max(float(np.nanmax(s["dv_cum_mps"].q75)) for s in stats.values())
        symlog_axis(ax1, "y", np.array(positive))
        ax1.set_ylim(0, max(top, *(bound if len(bound) else [0.0])) * 1.6 or 1.0)
    else:
        placeholder(ax1, "no telemetry: per-step cumulative Δv unavailable")
    ax1.set_xlabel(f"time since episode start (s, log; control step = {ctx.dt:g} s)")
    ax1.set_ylabel("cumulative Δv (m/s, symmetric log)")
    ax1.set_title("Mean cumulative Δv over time, interquartile band\n"
                  "(ended episodes hold their final value)")

    keys = ctx.episode_controllers()
    if keys and "delta_v_mps" in ctx.episodes:
        df = ctx.episodes.assign(name=ctx.episodes["controller"].astype(str).map(display_name))
        names = [display_name(k) for k in keys]
        pal = {display_name(k): color(k) for k in keys}
        extra = _bound_band(ax2, bound)
        sns.boxplot(data=df, x="name", y="delta_v_mps", hue="name", order=names,
                    hue_order=names, palette=pal, showfliers=False, ax=ax2, legend=False,
                    boxprops={"alpha": 0.55}, width=0.6)
        # the episodes as points, with a seeded jitter (seaborn's uses the global RNG)
        rng = np.random.default_rng(0)
        pos_of = {n: i for i, n in enumerate(names)}
        xs = df["name"].map(pos_of).to_numpy(float) + rng.uniform(-0.22, 0.22, len(df))
        ax2.scatter(xs, df["delta_v_mps"], s=5, color="0.2", alpha=0.5, lw=0, zorder=3,
                    rasterized=True)  # thousands of points: keep the SVG small
        dv = df["delta_v_mps"].to_numpy(float)
        top = float(np.nanmax(dv)) if len(dv) else 1.0
        symlog_axis(ax2, "y", np.concatenate([np.quantile(dv[dv > 0], [0.05])
                                              if np.any(dv > 0) else [], bound]))
        ax2.set_ylim(0, max(top, *(bound if len(bound) else [0.0])) * 1.8 or 1.0)
        ax2.tick_params(axis="x", rotation=25)
        ax2.legend(handles=[Patch(facecolor="0.6", alpha=0.55,
                                  label="box: quartiles; whiskers: 1.5 IQR"),
                            Line2D([], [], marker="o", ls="", color="0.2", markersize=3,
                                   label="episodes"), *extra],
                   loc="upper left", bbox_to_anchor=(0.0, -0.4), fontsize=9, ncol=2)
    else:
        placeholder(ax2, "no episodes")
    ax2.set_xlabel("controller")
    ax2.set_ylabel("Δv at episode end (m/s, symmetric log)")
    ax2.set_title("Total Δv per episode")
    fig.suptitle("Cumulative delta-v, with the per-episode lower bound", fontsize=14)
    fig.tight_layout()
    return fig


RATIO_LINES = (1.0, 10.0, 100.0, 1000.0)


def draw_dv_vs_bound(ctx: FigureContext) -> plt.Figure:
    title = "Delta-v against its lower bound"
    keys = ctx.episode_controllers()
    if not keys:
        return placeholder_figure(title, "no episodes")
    missing = ctx.missing_episode_columns("dv_vs_bound", ["delta_v_mps", "dv_bound_mps"])
    if missing:
        return placeholder_figure(title, "episodes.parquet has no " + ", ".join(missing))
    df = ctx.episodes.copy()
    ok = (df["delta_v_mps"] > 0) & (df["dv_bound_mps"] > 0)
    skipped = df[~ok].groupby("controller").size()
    skipped = skipped[skipped > 0]
    pos = df[ok]
    fig, ax = plt.subplots(figsize=(10.5, 7))
    if pos.empty:
        placeholder(ax, "no episode with positive Δv and positive bound")
    else:
        collided = (~pos["success"].astype(bool)) if "success" in pos else pd.Series(
            False, index=pos.index)
        handles = []
        for key in keys:
            g = pos[pos["controller"] == key]
            if g.empty:
                continue
            ratio = float(np.median(g["delta_v_mps"] / g["dv_bound_mps"]))
            label = f"{display_name(key)} (median {ratio:,.3g}× the bound)"
            hit = collided.loc[g.index].to_numpy()
            ax.scatter(g.loc[~hit, "dv_bound_mps"], g.loc[~hit, "delta_v_mps"], s=18,
                       color=color(key), alpha=0.6, lw=0, label=label, rasterized=True,
                       zorder=3)
            if hit.any():
                ax.scatter(g.loc[hit, "dv_bound_mps"], g.loc[hit, "delta_v_mps"], s=42,
                           color=color(key), marker="X", edgecolor="black", lw=0.5,
                           alpha=0.9, label=f"_{key} collisions", zorder=4)
            handles.append(Line2D([], [], ls="", marker="o", color=color(key), label=label))
        handles.append(Line2D([], [], ls="", marker="X", color="0.5", markeredgecolor="black",
                              label="episode ended in a collision"))
        ax.set_xscale("log")
        ax.set_yscale("log")
        x_lo, x_hi = float(pos["dv_bound_mps"].min()), float(pos["dv_bound_mps"].max())
        y_lo, y_hi = float(pos["delta_v_mps"].min()), float(pos["delta_v_mps"].max())
        xl = (x_lo / 1.12, x_hi * 1.12)
        yl = (y_lo / 1.4, y_hi * 1.4)
        xs = np.array(xl)
        for k in RATIO_LINES:
            if k * xl[1] < yl[0] or k * xl[0] > yl[1]:
                continue  # outside the view
            optimal = k == 1.0
            ax.plot(xs, k * xs, color="black", lw=1.4 if optimal else 0.9,
                    ls="--" if optimal else ":", zorder=2,
                    label="Δv = bound (y = x, optimal)" if optimal else f"_{k:g}x")
            y_txt = k * xl[1] / 1.03
            if yl[0] < y_txt < yl[1]:
                ax.text(xl[1] / 1.02, y_txt, "Δv = bound" if optimal else f"{k:g}× bound",
                        ha="right", va="top", fontsize=8.5, color="0.2", zorder=5,
                        bbox={"facecolor": "white", "alpha": 0.75, "edgecolor": "none",
                              "pad": 1.0})
        handles.append(Line2D([], [], color="black", lw=1.4, ls="--",
                              label="Δv = bound (y = x, optimal)"))
        handles.append(Line2D([], [], color="black", lw=0.9, ls=":",
                              label="10×, 100×, 1000× the bound"))
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        plain_log_ticks(ax.xaxis, *xl)
        plain_log_ticks(ax.yaxis, *yl)
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    if len(skipped):
        text = "not drawn (Δv or bound ≤ 0, log axes): " + ", ".join(
            f"{display_name(k)} {n}" for k, n in skipped.items()) + " episodes"
        ax.annotate(text, xy=(0, 0), xycoords="axes fraction", xytext=(0, -42),
                    textcoords="offset points", ha="left", va="top", fontsize=8.5,
                    color="0.3")
        ctx.note("dv_vs_bound: episodes with non-positive delta-v or bound are not drawn "
                 "(log axes): " + ", ".join(f"{display_name(k)} {n}"
                                            for k, n in skipped.items()) + ".")
    ax.set_xlabel("per-episode Δv lower bound (m/s, log)")
    ax.set_ylabel("episode Δv used (m/s, log)")
    ax.set_title("Delta-v used against the scenario's lower bound, per episode\n"
                 "(height above the dashed line = how many times the bound was spent)")
    return fig
