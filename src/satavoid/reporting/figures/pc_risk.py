"""Risk figure: the collision probability (Pc) of the flown trajectory per episode, against
the delta-v spent, and its distribution per controller, with the operational decision
thresholds (act above Pc = 1e-4, aim below 1e-5)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from satavoid.reporting.tables import display_name

from .common import HIT_COLOR, FigureContext, color, placeholder_figure, symlog_axis

PC_ACTION = 1e-4  # manoeuvre above this Pc (GEO practice; docs/risk.md)
PC_TARGET = 1e-5  # and aim below this one
PC_FLOOR = 1e-10  # smaller Pc are drawn here (and counted in a note)
TARGET_COLOR = "#1a9641"


def _thresholds(ax: plt.Axes) -> list[Line2D]:
    ax.axvline(PC_ACTION, color=HIT_COLOR, lw=1.5, ls="--", zorder=2)
    ax.axvline(PC_TARGET, color=TARGET_COLOR, lw=1.5, ls="-.", zorder=2)
    return [Line2D([], [], color=HIT_COLOR, lw=1.5, ls="--",
                   label=f"action threshold: manoeuvre if Pc > {PC_ACTION:.0e}"),
            Line2D([], [], color=TARGET_COLOR, lw=1.5, ls="-.",
                   label=f"target after a manoeuvre: Pc < {PC_TARGET:.0e}")]


def draw_risk(ctx: FigureContext) -> plt.Figure:
    title = "Collision probability of the flown trajectories"
    keys = ctx.episode_controllers()
    if not keys:
        return placeholder_figure(title, "no episodes")
    if "pc_final" not in ctx.episodes:
        ctx.note("risk: episodes.parquet has no pc_final column (the evaluation computed no "
                 "collision probability); placeholder figure.")
        return placeholder_figure(title, "no pc_final in episodes.parquet\n(collision "
                                         "probability not evaluated)")
    eps = ctx.episodes[np.isfinite(ctx.episodes["pc_final"].to_numpy(float))]
    if eps.empty:
        ctx.note("risk: pc_final is missing (NaN) for every episode; placeholder figure.")
        return placeholder_figure(title, "pc_final is NaN for every episode")
    n_nan = len(ctx.episodes) - len(eps)
    if n_nan:
        ctx.note(f"risk: {n_nan} episodes without a pc_final (NaN) are not drawn.")
    has_dv = "delta_v_mps" in eps
    if not has_dv:
        ctx.missing_episode_columns("risk", ["delta_v_mps"])
    keys = [k for k in keys if k in set(eps["controller"])]
    pc = np.clip(eps["pc_final"].to_numpy(float), PC_FLOOR, None)
    x_lo = min(float(pc.min()) / 3, PC_TARGET / 5)
    x_hi = max(float(pc.max()) * 3, PC_ACTION * 5)
    x_hi = min(x_hi, 3.0)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(16, 6.8), gridspec_kw={"width_ratios":
                                                                          [1.15, 1]})
    # (a) delta-v against the flown Pc, one point per episode
    dv_all = eps["delta_v_mps"].to_numpy(float) if has_dv else np.zeros(len(eps))
    for key in keys:
        g = eps[eps["controller"] == key]
        x = np.clip(g["pc_final"].to_numpy(float), PC_FLOOR, None)
        y = g["delta_v_mps"].to_numpy(float) if has_dv else np.zeros(len(g))
        ax1.scatter(x, y, s=16, color=color(key), alpha=0.6, lw=0, rasterized=True,
                    label=display_name(key), zorder=3)
    ax1.axvspan(PC_ACTION, x_hi, color=HIT_COLOR, alpha=0.06, lw=0, zorder=0)
    lines = _thresholds(ax1)
    ax1.set_xscale("log")
    ax1.set_xlim(x_lo, x_hi)
    top = float(np.nanmax(dv_all)) if len(dv_all) else 0.0
    if top > 0:
        symlog_axis(ax1, "y", np.quantile(dv_all[dv_all > 0], [0.05]))
        ax1.set_ylim(0, top * 1.8)
    ax1.set_xlabel("Pc of the flown trajectory (pc_final, log)")
    ax1.set_ylabel("episode Δv (m/s, symmetric log)" if has_dv
                   else "episode Δv (not in episodes.parquet)")
    ax1.set_title("(a) Δv spent against the residual collision probability, per episode")
    med = eps.groupby("controller")["pc_final"].median().clip(lower=PC_FLOOR)
    handles = [Line2D([], [], ls="", marker="o", markersize=6, color=color(k),
                      label=f"{display_name(k)} (median Pc {med[k]:.1e})") for k in keys]
    ax1.legend(handles=handles + lines, loc="upper left", bbox_to_anchor=(0.0, -0.13), ncol=2,
               fontsize=9)
    at_floor = int((eps["pc_final"].to_numpy(float) < PC_FLOOR).sum())
    if at_floor:
        ax1.text(0.01, 0.99, f"{at_floor} episodes with Pc < {PC_FLOOR:.0e} drawn at "
                 f"{PC_FLOOR:.0e}", transform=ax1.transAxes, ha="left", va="top", fontsize=8.5,
                 color="0.3")

    # (b) distribution: share of episodes with Pc at or below x
    ecdf_handles = []
    for key in keys:
        v = np.sort(np.clip(eps.loc[eps["controller"] == key, "pc_final"].to_numpy(float),
                            PC_FLOOR, None))
        share = 100.0 * np.arange(1, len(v) + 1) / len(v)
        ax2.step(np.concatenate([[x_lo], v]), np.concatenate([[0.0], share]), where="post",
                 color=color(key), lw=2)
        below = 100.0 * float(np.mean(v <= PC_TARGET))
        above = 100.0 * float(np.mean(v > PC_ACTION))
        ecdf_handles.append(Line2D([], [], color=color(key), lw=2,
                                   label=f"{display_name(key)}: {below:.0f}% ≤ 1e-5, "
                                         f"{above:.0f}% > 1e-4, ΣPc {v.sum():.2g}"))
    if "pc_initial" in eps:
        p0 = eps.drop_duplicates("episode")["pc_initial"].to_numpy(float)
        p0 = np.sort(np.clip(p0[np.isfinite(p0)], PC_FLOOR, None))
        if len(p0):
            ax2.step(np.concatenate([[x_lo], p0]),
                     np.concatenate([[0.0], 100.0 * np.arange(1, len(p0) + 1) / len(p0)]),
                     where="post", color="black", lw=1.6, ls=(0, (4, 2)))
            ecdf_handles.append(Line2D([], [], color="black", lw=1.6, ls=(0, (4, 2)),
                                       label="planned threats, no action (pc_initial)"))
    _thresholds(ax2)
    ax2.set_xscale("log")
    ax2.set_xlim(x_lo, x_hi)
    ax2.set_ylim(0, 102)
    ax2.set_xlabel("Pc of the flown trajectory (pc_final, log)")
    ax2.set_ylabel("share of episodes with Pc ≤ x (%)")
    ax2.set_title("(b) Distribution of the flown Pc per controller (cumulative)")
    ax2.legend(handles=ecdf_handles, loc="upper left", bbox_to_anchor=(0.0, -0.13),
               fontsize=9)
    fig.suptitle("Collision probability (Pc) of the flown trajectories, with the decision "
                 "thresholds", fontsize=13.5)
    fig.tight_layout()
    return fig
