"""Trajectory figure: how far each controller takes the agent from its slot, in the RTN
frame of the slot (metres to kilometres), not the 42,000 km inertial orbit where every
controller's path is the same ring."""

from __future__ import annotations

import math
from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from satavoid.reporting.tables import display_name

from .common import (
    FigureContext,
    StepStats,
    _held_matrix,
    color,
    fmt_num,
    matrix_stats,
    placeholder_figure,
    symlog_axis,
)

OFFSET_COLS = ("offset_r_m", "offset_t_m", "offset_n_m")
COMPONENT_COLORS = {"offset_r_m": "#1b9e77", "offset_t_m": "#d95f02", "offset_n_m": "#7570b3"}
COMPONENT_LABELS = {"offset_r_m": "radial R", "offset_t_m": "along-track T",
                    "offset_n_m": "cross-track N"}
EPISODE_STYLES = ("-", "--", ":", "-.")


def _sample_episodes(ctx: FigureContext, keys: Sequence[str]) -> list[int]:
    n = ctx.params.report.sample_episodes
    if ctx.episodes.empty:
        return []
    sets = [set(ctx.episodes.loc[ctx.episodes["controller"] == k, "episode"].astype(int))
            for k in keys]
    common = sorted(set.intersection(*sets)) if sets else []
    if not common:
        return []
    # prefer episodes where the controllers' outcomes differ (the instructive ones)
    sub = ctx.episodes[ctx.episodes["episode"].isin(common)]
    col = "outcome" if "outcome" in sub else "success"
    spread = sub.groupby("episode")[col].agg(lambda s: s.nunique()).sort_index()
    chosen = list(spread[spread > 1].index[:n])
    chosen += [e for e in common if e not in chosen][: n - len(chosen)]
    return sorted(int(e) for e in chosen)


def _with_offsets(ctx: FigureContext, keys: Sequence[str]) -> list[str]:
    out = []
    for key in keys:
        try:
            cols = set(ctx.telemetry.columns(key))
        except Exception as err:  # a broken partition must not sink the report
            ctx.note(f"trajectories: telemetry of {display_name(key)} unreadable ({err}).")
            continue
        missing = [c for c in OFFSET_COLS if c not in cols]
        if missing:
            ctx.note(f"trajectories: telemetry of {display_name(key)} has no "
                     f"{', '.join(missing)}; left out.")
            continue
        out.append(key)
    return out


def _distance_stats(ctx: FigureContext, key: str) -> StepStats | None:
    df = ctx.telemetry.read(key, ["episode", "step", *OFFSET_COLS])
    if df.empty:
        return None
    d = np.sqrt(np.sum(df[list(OFFSET_COLS)].to_numpy(float) ** 2, axis=1))
    return matrix_stats(_held_matrix(df["episode"].to_numpy(), df["step"].to_numpy(), d))


def _unit(extent_m: float) -> tuple[float, str]:
    return (1000.0, "km") if extent_m >= 2000.0 else (1.0, "m")


def draw_trajectories(ctx: FigureContext) -> plt.Figure:
    title = "Distance from the nominal slot"
    keys = [k for k in ctx.telemetry.controllers() if k in set(ctx.episode_controllers())]
    if not keys:
        return placeholder_figure(title, "no telemetry for the evaluated episodes")
    keys = _with_offsets(ctx, keys)
    if not keys:
        return placeholder_figure(title, "the telemetry has no offset_r_m / offset_t_m / "
                                         "offset_n_m columns (offset from the slot)")
    stats = {k: s for k in keys if (s := _distance_stats(ctx, k)) is not None}
    eps = _sample_episodes(ctx, keys)
    n_cols = min(3, len(keys))
    n_rows = math.ceil(len(keys) / n_cols)
    fig = plt.figure(figsize=(15, 5.4 + 3.6 * n_rows))
    outer = fig.add_gridspec(2, 1, height_ratios=(1.45, n_rows), hspace=0.5)
    grid = outer[1].subgridspec(n_rows, n_cols, hspace=0.62, wspace=0.22)
    ax = fig.add_subplot(outer[0])
    tol = ctx.params.env.station_keeping_tolerance_m
    top = max((float(np.nanmax(s.q75)) for s in stats.values()), default=0.0)
    positive = []
    km = 1000.0  # panel (a) is drawn in km
    for key, s in stats.items():
        t = s.step * ctx.dt
        beyond = float(np.mean(s.final > tol)) if s.final is not None else float("nan")
        ax.plot(t, s.median / km, color=color(key), lw=2.2, zorder=3,
                label=f"{display_name(key)} (median; {100 * beyond:.0f}% end beyond "
                      f"{tol / km:,.0f} km)")
        ax.fill_between(t, s.q25 / km, s.q75 / km, color=color(key), alpha=0.16, lw=0)
        positive += [v / km for v in (s.median[-1], s.q25[-1], s.q75[-1]) if v > 0]
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Patch(facecolor="0.5", alpha=0.3, label="interquartile range"))
    show_tol = 0 < top and tol <= 2.0 * top
    if show_tol:
        ax.axhline(tol / km, color="black", lw=1.4, ls="--", zorder=4)
        handles.append(Line2D([], [], color="black", lw=1.4, ls="--",
                              label=f"station-keeping tolerance {tol / km:,.0f} km "
                                    "(beyond it at the end: timeout)"))
    elif top > 0:
        ax.text(0.99, 0.97, f"station-keeping tolerance {tol / km:,.0f} km: above this "
                "axis (every controller stays inside)", transform=ax.transAxes, ha="right",
                va="top", fontsize=9, color="0.25")
    if top > 0:
        symlog_axis(ax, "y", np.array(positive) if positive else np.array([top / km]))
        ax.set_ylim(0, max(top, tol if show_tol else 0.0) * 1.4 / km)
    t_end = max((len(s.step) for s in stats.values()), default=1) * ctx.dt
    ax.set_xlim(0, t_end)
    ax.set_xlabel("time since episode start (s)")
    ax.set_ylabel("distance from the slot (km, symmetric log)")
    n_ep = max((s.episodes for s in stats.values()), default=0)
    ax.set_title(f"(a) Distance of the agent from its nominal (no-thrust) slot, all {n_ep:,} "
                 "evaluation episodes per controller\n(ended episodes hold their last value)")
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3,
              fontsize=9)

    # (b) per controller: the RTN components of the sample episodes, each on its own scale
    outcome = ctx.episodes.set_index(["controller", "episode"])["outcome"] \
        if "outcome" in ctx.episodes else None
    for i, key in enumerate(keys):
        axk = fig.add_subplot(grid[i // n_cols, i % n_cols])
        df = ctx.telemetry.read(key, ["episode", "step", "t_s", *OFFSET_COLS], eps) \
            if eps else None
        if df is None or df.empty:
            axk.text(0.5, 0.5, "no sample episode", transform=axk.transAxes, ha="center")
            continue
        extent = float(np.abs(df[list(OFFSET_COLS)].to_numpy(float)).max())
        sc, unit = _unit(extent)
        parts = []
        for j, ep in enumerate(eps):
            g = df[df["episode"] == ep].sort_values("step")
            if g.empty:
                continue
            t = np.concatenate([[0.0], g["t_s"].to_numpy(float)])
            for col in OFFSET_COLS:
                y = np.concatenate([[0.0], g[col].to_numpy(float)]) / sc
                axk.plot(t, y, color=COMPONENT_COLORS[col], lw=1.5,
                         ls=EPISODE_STYLES[j % len(EPISODE_STYLES)])
            o = outcome.get((key, ep)) if outcome is not None else None
            parts.append(f"ep {ep}: {o}" if o else f"ep {ep}")
        if extent == 0:
            axk.text(0.5, 0.75, "no thrust: stays on its slot", transform=axk.transAxes,
                     ha="center", fontsize=9, color="0.3")
        axk.axhline(0, color="0.5", lw=0.8)
        axk.set_title(f"(b) {display_name(key)}\n" + ", ".join(parts), fontsize=10)
        axk.set_xlabel("time since episode start (s)")
        axk.set_ylabel(f"offset from the slot ({unit})")
        axk.yaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: fmt_num(v)))
    comp = [Line2D([], [], color=COMPONENT_COLORS[c], lw=2, label=COMPONENT_LABELS[c])
            for c in OFFSET_COLS]
    comp += [Line2D([], [], color="0.3", ls=EPISODE_STYLES[j % len(EPISODE_STYLES)],
                    label=f"episode {e}") for j, e in enumerate(eps)]
    fig.legend(handles=comp, loc="lower center", ncol=len(comp), fontsize=9.5,
               bbox_to_anchor=(0.5, 0.0), title="(b) RTN components of the offset, per sample "
               "episode (each panel on its own scale)", title_fontsize=9.5)
    fig.suptitle("Where the controllers take the agent: offset from its slot in the RTN frame "
                 f"(sample episodes: {', '.join(map(str, eps)) or 'none'})", fontsize=13.5,
                 y=0.995)
    fig.subplots_adjust(top=0.93, bottom=0.1 + 0.03 * (2 - min(n_rows, 2)))
    return fig
