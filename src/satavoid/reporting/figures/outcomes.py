"""Outcome figure: every episode's outcome per controller, as stacked bars."""

from __future__ import annotations

from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from satavoid.evaluation.metrics import wilson_interval
from satavoid.reporting.tables import display_name, order_controllers

from .common import OUTCOME_COLORS, FigureContext, placeholder_figure, write_plot_csv

OUTCOMES = ("success", "timeout", "fuel_depleted", "collision")  # bottom-up
OUTCOME_LABELS = {
    "success": "mission success (no collision, in the slot, fuel left)",
    "timeout": "timeout (survived, outside the station-keeping tolerance)",
    "fuel_depleted": "fuel depleted",
    "collision": "collision",
}


def _ci(m: dict[str, Any], key: str, k: int, n: int) -> tuple[float, float]:
    ci = m.get(f"{key}_ci95")
    if ci and len(ci) == 2 and ci[0] is not None and ci[1] is not None:
        return float(ci[0]), float(ci[1])
    return wilson_interval(k, n) if n > 0 else (0.0, 1.0)


def _terminations(ctx: FigureContext, key: str, m: dict[str, Any], n: int
                  ) -> dict[str, int] | None:
    """metrics.json's terminations, else counted from episodes.parquet, else None."""
    term = m.get("terminations")
    if isinstance(term, dict) and all(o in term for o in OUTCOMES):
        return {o: int(term[o]) for o in OUTCOMES}
    eps = ctx.episodes
    if not eps.empty and "outcome" in eps:
        g = eps[eps["controller"] == key]
        if len(g) == n and n > 0:
            ctx.note(f"success_collision_rates: {display_name(key)} has no terminations in "
                     "metrics.json; counted from episodes.parquet.")
            return {o: int((g["outcome"] == o).sum()) for o in OUTCOMES}
    return None


def draw_success_collision_rates(ctx: FigureContext) -> plt.Figure:
    keys = order_controllers(ctx.metrics)
    if not keys:
        return placeholder_figure("Episode outcomes", "no controller in metrics.json")
    rows = []
    for k in keys:
        m = ctx.metrics[k]
        n = int(m.get("episodes") or 0)
        s = float(m["success_rate"])  # the paper's sense: no collision
        term = _terminations(ctx, k, m, n)
        if term is None:  # only the two rates: no-collision (unsplit) and collision
            ctx.note(f"success_collision_rates: {display_name(k)} has no terminations; drawn "
                     "as no collision / collision only.")
            coll = int(round((1 - s) * n))
            term = {"success": None, "timeout": None, "fuel_depleted": None, "collision": coll}
        mission_k = term["success"]
        if "mission_success_rate" in m and m["mission_success_rate"] is not None:
            mission = float(m["mission_success_rate"])
        else:
            mission = mission_k / n if (mission_k is not None and n) else float("nan")
        m_lo, m_hi = (_ci(m, "mission_success_rate", int(round(mission * n)), n)
                      if np.isfinite(mission) else (np.nan, np.nan))
        s_lo, s_hi = _ci(m, "success_rate", int(round(s * n)), n)
        rows.append({"controller": k, "name": display_name(k), "episodes": n, "term": term,
                     "mission": mission, "m_lo": m_lo, "m_hi": m_hi, "success_rate": s,
                     "s_lo": s_lo, "s_hi": s_hi})

    x = np.arange(len(keys))
    w = 0.62
    fig, ax = plt.subplots(figsize=(max(10.0, 1.6 * len(keys) + 3.0), 6.5))
    for xi, r in zip(x, rows):
        n = max(r["episodes"], 1)
        bottom = 0.0
        split = r["term"]["success"] is not None
        for o in OUTCOMES:
            c = r["term"][o]
            if c is None:
                if o == "success":  # unsplit no-collision share
                    h = 100.0 * (n - r["term"]["collision"]) / n
                    ax.bar(xi, h, w, bottom=0.0, color="0.75", edgecolor="white", lw=0.8,
                           hatch="//", gid=f"outcome:{r['controller']}:no_collision")
                    bottom = h
                continue
            h = 100.0 * c / n
            ax.bar(xi, h, w, bottom=bottom, color=OUTCOME_COLORS[o], edgecolor="white",
                   lw=0.8, gid=f"outcome:{r['controller']}:{o}")
            if h >= 7.0:
                ax.text(xi, bottom + h / 2, f"{h:.1f}%\n({c:,})", ha="center", va="center",
                        fontsize=8.5, color="black" if o != "collision" else "white")
            bottom += h
        if split and np.isfinite(r["mission"]):
            mv = 100 * r["mission"]
            err = [[max(mv - 100 * r["m_lo"], 0.0)], [max(100 * r["m_hi"] - mv, 0.0)]]
            ax.errorbar(xi - w / 4, mv, yerr=err,
                        fmt="none", ecolor="0.1", capsize=4, lw=1.3, zorder=4)
    sv = np.array([100 * r["success_rate"] for r in rows])
    s_err = np.clip(np.array([[100 * r["success_rate"] - 100 * r["s_lo"] for r in rows],
                              [100 * r["s_hi"] - 100 * r["success_rate"] for r in rows]]),
                    0, None)
    ax.errorbar(x + w / 4, sv, yerr=s_err, fmt="none", ecolor="black", capsize=4, lw=1.3,
                zorder=5)
    ax.plot(x + w / 4, sv, ls="", marker="D", markersize=8, color="white",
            markeredgecolor="black", markeredgewidth=1.6, zorder=6, gid="no-collision")
    for xi, r in zip(x, rows):  # rates above the bars, outside the data
        ms = f"{100 * r['mission']:.1f}%" if np.isfinite(r["mission"]) else "—"
        ax.text(xi, 102.5, f"mission {ms}\nno coll. {100 * r['success_rate']:.1f}%",
                ha="center", va="bottom", fontsize=8.5, color="0.15")
    ax.set_xticks(x, [r["name"] for r in rows])
    ax.set_xlim(-0.6, len(keys) - 0.4)
    ax.set_ylim(0, 112)
    ax.set_yticks(range(0, 101, 20))
    ax.grid(axis="x", visible=False)
    ax.set_ylabel("share of evaluation episodes (%)")
    ax.set_xlabel("controller")
    ns = [r["episodes"] for r in rows]
    n_text = f"{ns[0]:,} episodes each" if len(set(ns)) == 1 else "episodes: " + ", ".join(
        f"{r['name']} {r['episodes']:,}" for r in rows)
    ax.set_title(f"Episode outcomes per controller ({n_text}): mission success at the bottom, "
                 "the paper's\nsuccess rate (no collision = all but the top segment) marked ◇",
                 fontsize=11.5)
    handles = [Patch(facecolor=OUTCOME_COLORS[o], label=OUTCOME_LABELS[o])
               for o in OUTCOMES]
    if any(r["term"]["success"] is None for r in rows):
        handles.append(Patch(facecolor="0.75", hatch="//", edgecolor="white",
                             label="no collision (outcomes not split)"))
    handles += [
        Line2D([], [], color="0.1", marker="_", markersize=10, lw=1.3,
               label="mission success: Wilson 95% CI"),
        Line2D([], [], ls="-", marker="D", color="black", markerfacecolor="white",
               markersize=7, lw=1.3,
               label="no collision (the paper's success rate)\nwith its Wilson 95% CI"),
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
              fontsize=9, frameon=True)
    write_plot_csv(ctx, "success.csv", pd.DataFrame({
        "controller": keys, "name": [r["name"] for r in rows],
        "success_rate": [r["success_rate"] for r in rows],
        "collision_rate": [float(ctx.metrics[k].get("collision_rate", 1 - r["success_rate"]))
                           for k, r in zip(keys, rows)],
        "success_ci95_lo": [r["s_lo"] for r in rows],
        "success_ci95_hi": [r["s_hi"] for r in rows],
        "mission_success_rate": [r["mission"] for r in rows],
        **{f"share_{o}": [(r["term"][o] / r["episodes"]) if r["term"][o] is not None
                          and r["episodes"] else float("nan") for r in rows]
           for o in OUTCOMES},
    }))
    return fig
