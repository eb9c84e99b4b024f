"""Encounter figures: one avoidance and one collision episode, in a local frame co-moving
with the nominal slot (agent, nearest debris, thrust, closest approach), with the
separation and the thrust over time."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.lines import Line2D

from satavoid.astro.dynamics import rtn_basis
from satavoid.reporting.tables import display_name

from .common import (
    AGENT_COLOR,
    DEBRIS_COLOR,
    HIT_COLOR,
    THRUST_COLOR,
    FigureContext,
    danger_zone,
    fmt_m,
    placeholder_figure,
)


# ------------------------------------------------------------------ encounter samples
def pick_avoidance_episode(episodes: pd.DataFrame) -> tuple[str, int] | None:
    """A success on a collision course: the smallest-min-distance success of the first of
    ppo, rule_based, impulsive, optimal, dqn, preferring outcome "success" (over fuel-depleted
    or timed-out survivals) and scenarios that no-action collided in."""
    if episodes.empty:
        return None
    na_hits = set(episodes.loc[(episodes["controller"] == "no_action")
                               & (episodes["outcome"] == "collision"), "episode"].astype(int))
    for key in ("ppo", "rule_based", "impulsive", "optimal", "dqn"):
        g = episodes[(episodes["controller"] == key) & episodes["success"].astype(bool)]
        if g.empty:
            continue
        clean = g["outcome"] == "success"  # a real success, not a fuel-out or timeout
        threat = g["episode"].astype(int).isin(na_hits)
        for mask in (clean & threat, clean, threat, None):
            cand = g if mask is None else g[mask]
            if not cand.empty:
                row = cand.sort_values(["min_distance_m", "episode"]).iloc[0]
                return key, int(row["episode"])
    return None


def pick_collision_episode(episodes: pd.DataFrame, prefer_episode: int | None = None
                           ) -> tuple[str, int] | None:
    """A no-action collision (the avoidance sample's scenario if it collided), else any."""
    if episodes.empty:
        return None
    for key in ("no_action", "rule_based", "impulsive", "dqn", "ppo", "optimal"):
        g = episodes[(episodes["controller"] == key) & (episodes["outcome"] == "collision")]
        if g.empty:
            continue
        if prefer_episode is not None and prefer_episode in set(g["episode"].astype(int)):
            return key, int(prefer_episode)
        return key, int(g.sort_values("episode").iloc[0]["episode"])
    return None


ENCOUNTER_COLS = ("step", "t_s", "r_x_m", "r_y_m", "r_z_m", "v_x_mps", "v_y_mps", "v_z_mps",
                  "action_x", "action_y", "action_z", "d_min_m", "debris_x_m", "debris_y_m",
                  "debris_z_m", "offset_r_m", "offset_t_m", "offset_n_m", "nearest_debris")


def _encounter(ctx: FigureContext, name: str, pick: tuple[str, int] | None, kind: str
               ) -> plt.Figure:
    title = "Avoidance sample" if kind == "avoidance" else "Collision sample"
    if pick is None:
        what = ("no successful episode" if kind == "avoidance" else "no collision")
        ctx.note(f"{name}: {what} in episodes.parquet; placeholder figure.")
        return placeholder_figure(title, f"{what} among the evaluated episodes")
    key, ep = pick
    if key not in ctx.telemetry.controllers():
        ctx.note(f"{name}: no telemetry for {display_name(key)}; placeholder figure.")
        return placeholder_figure(title, f"no telemetry for {display_name(key)} episode {ep}")
    missing = [c for c in ENCOUNTER_COLS if c not in set(ctx.telemetry.columns(key))]
    if missing:
        ctx.note(f"{name}: telemetry of {display_name(key)} has no {', '.join(missing)}; "
                 "placeholder figure.")
        return placeholder_figure(title, "telemetry lacks " + ", ".join(missing))
    g = ctx.telemetry.read(key, ["episode", *ENCOUNTER_COLS], [ep]).sort_values("step")
    if g.empty:
        return placeholder_figure(title, f"episode {ep} missing from telemetry")
    row = ctx.episodes[(ctx.episodes["controller"] == key)
                       & (ctx.episodes["episode"] == ep)].iloc[0]
    r = g[["r_x_m", "r_y_m", "r_z_m"]].to_numpy(float)
    v = g[["v_x_mps", "v_y_mps", "v_z_mps"]].to_numpy(float)
    deb = g[["debris_x_m", "debris_y_m", "debris_z_m"]].to_numpy(float)
    act = g[["action_x", "action_y", "action_z"]].to_numpy(float)
    basis = rtn_basis(r, v)  # (n, 3, 3): rows R, T, N
    # co-moving frame of the nominal slot, RTN axes: agent = its offset, debris = offset + rel
    agent = g[["offset_r_m", "offset_t_m", "offset_n_m"]].to_numpy(float)
    debris = agent + np.einsum("nij,nj->ni", basis, deb - r)
    if ctx.params.physics.thrust_frame == "rtn":
        thrust = act
    else:
        thrust = np.einsum("nij,nj->ni", basis, act)
    # closest approach: inside the step with the smallest d_min_m, by linear interpolation
    i = int(np.argmin(g["d_min_m"].to_numpy()))
    d_ca = float(g["d_min_m"].iloc[i])
    if i > 0:
        rel0, rel1 = debris[i - 1] - agent[i - 1], debris[i] - agent[i]
        dr = rel1 - rel0
        s = float(np.clip(-(rel0 @ dr) / max(dr @ dr, 1e-12), 0, 1))
        a_ca = agent[i - 1] + s * (agent[i] - agent[i - 1])
        d_ca_pt = debris[i - 1] + s * (debris[i] - debris[i - 1])
        t_ca = float(g["t_s"].iloc[i - 1] + s * (g["t_s"].iloc[i] - g["t_s"].iloc[i - 1]))
    else:
        a_ca, d_ca_pt, t_ca = agent[0], debris[0], float(g["t_s"].iloc[0])
    # step-0 state: the agent starts on its nominal slot
    agent0 = np.vstack([np.zeros(3), agent])
    ap = agent0 - a_ca
    dp = debris - a_ca
    # the debris path follows the object nearest at closest approach only (the nearest one
    # can change during an episode; joining different objects would draw a false path)
    nid = g["nearest_debris"].to_numpy()
    dp[nid != nid[i]] = np.nan
    lo, hi = max(0, i - 8), min(len(g), i + 9)
    excursion = float(np.linalg.norm(ap[lo:hi + 1], axis=1).max()) if hi > lo else 0.0
    half = max(3.0 * d_ca, 1.3 * excursion, 2.5 * ctx.r_eff)
    km = half >= 2000.0
    sc = 1e-3 if km else 1.0
    unit = "km" if km else "m"

    def clip(p: np.ndarray) -> np.ndarray:
        q = p.copy()
        q[np.any(np.abs(q) > half, axis=1)] = np.nan
        return q * sc

    # dense debris path (linear between samples), then clipped to the view cube
    seg = np.linspace(0, 1, 200)[:, None]
    dense = np.vstack([dp[j] + seg * (dp[j + 1] - dp[j]) for j in range(len(dp) - 1)]
                      ) if len(dp) > 1 else dp
    dense_a = np.vstack([ap[j] + seg * (ap[j + 1] - ap[j]) for j in range(len(ap) - 1)])

    fig = plt.figure(figsize=(16, 8))
    gs = fig.add_gridspec(2, 2, width_ratios=(1.1, 1), height_ratios=(3, 1.25), hspace=0.1,
                          wspace=0.12)
    ax = fig.add_subplot(gs[:, 0], projection="3d")
    ax2 = fig.add_subplot(gs[0, 1])
    ax3 = fig.add_subplot(gs[1, 1], sharex=ax2)
    A = clip(dense_a)
    D = clip(dense)
    ax.plot(A[:, 1], A[:, 0], A[:, 2], color=AGENT_COLOR, lw=2.4,
            label="agent trajectory (relative to its no-thrust orbit)")
    ax.plot(D[:, 1], D[:, 0], D[:, 2], color=DEBRIS_COLOR, lw=2.4,
            label="path of the debris nearest at closest approach")
    slot = -a_ca
    if np.all(np.abs(slot) <= half):
        s_ = slot * sc
        ax.scatter(s_[1], s_[0], s_[2], color="black", marker="P", s=60, depthshade=False,
                   label="agent's no-thrust orbit (nominal slot) at that time")
    # thrust arrows (at most 10), at the state before each thrusting step
    mag = np.linalg.norm(act, axis=1)
    idx = [j for j in range(lo, hi) if mag[j] > 1e-6 and np.all(np.abs(ap[j]) <= half)]
    if len(idx) > 10:
        idx = [idx[int(round(q))] for q in np.linspace(0, len(idx) - 1, 10)]
    if idx:
        base = ap[idx] * sc
        vec = thrust[idx] / np.maximum(np.linalg.norm(thrust[idx], axis=1, keepdims=True), 1e-12)
        vec = vec * np.minimum(mag[idx], 1.0)[:, None] * 0.18 * half * sc
        ax.quiver(base[:, 1], base[:, 0], base[:, 2], vec[:, 1], vec[:, 0], vec[:, 2],
                  color=THRUST_COLOR, lw=1.8, arrow_length_ratio=0.3,
                  label="thrust vector (length ∝ |action|)")
    ax.scatter(0, 0, 0, color=AGENT_COLOR, s=70, edgecolor="black", depthshade=False,
               label="agent at closest approach", zorder=5)
    dc = (d_ca_pt - a_ca) * sc
    ax.scatter(dc[1], dc[0], dc[2], color=DEBRIS_COLOR, s=70, edgecolor="black",
               depthshade=False, label="debris at closest approach", zorder=5)
    ax.plot([0, dc[1]], [0, dc[0]], [0, dc[2]], color="0.3", ls=":", lw=1)
    m = dc / 2
    if kind == "collision":
        ax.scatter(m[1], m[0], m[2], color=HIT_COLOR, marker="X", s=170, depthshade=False,
                   label=f"collision point (d = {d_ca:,.1f} m < r_eff)", zorder=6)
    else:
        ax.scatter(m[1], m[0], m[2], color="#7b3294", marker="*", s=150, depthshade=False,
                   label=f"closest approach (d = {fmt_m(d_ca)})", zorder=6)
    if ctx.r_eff * 25 > half:  # the r_eff sphere is visible at this scale
        u, w = np.mgrid[0:2 * np.pi:20j, 0:np.pi:10j]
        rs = ctx.r_eff * sc
        ax.plot_wireframe(rs * np.cos(u) * np.sin(w), rs * np.sin(u) * np.sin(w),
                          rs * np.cos(w), color=HIT_COLOR, lw=0.4, alpha=0.5,
                          label=f"r_eff = {ctx.r_eff:,.0f} m around the agent")
    lim = half * sc
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1), zoom=0.9)
    ax.set_xlabel(f"along-track T ({unit})")
    ax.set_ylabel(f"radial R ({unit})")
    ax.set_zlabel(f"cross-track N ({unit})")
    ax.set_title("Local frame co-moving with the nominal slot (RTN axes),\n"
                 "origin at the agent's position at closest approach", fontsize=10.5)
    ax.legend(loc="upper center", fontsize=8.5, bbox_to_anchor=(0.5, 0.02), ncol=2,
              frameon=True)

    # right: separation (top) and thrust (bottom) over time
    t = g["t_s"].to_numpy(float)
    t_prev = np.concatenate([[t[0] - ctx.dt], t[:-1]])
    sep = np.linalg.norm(deb - r, axis=1)
    dmin = g["d_min_m"].to_numpy(float)
    floor = 0.3 * min(ctx.r_eff, max(float(np.min(dmin)), 1e-3))
    zone = danger_zone(ax2, ctx.r_eff, ctx.d_safe, floor)
    ax2.plot(t, np.clip(sep, floor, None), color=DEBRIS_COLOR, lw=2, marker="o", markersize=3,
             label="distance to nearest debris (end of each step)")
    ax2.step(np.concatenate([t_prev[:1], t]), np.clip(np.concatenate([dmin[:1], dmin]), floor,
                                                      None),
             where="pre", color="0.25", lw=1.1, label="closest approach within each step")
    for a_ in (ax2, ax3):
        a_.axvline(t_ca, color="#7b3294", lw=1.2, ls="-.")
    ax2.set_yscale("log")
    ax2.set_ylim(floor, None)
    ax2.set_ylabel("distance (m, log)")
    ax2.tick_params(labelbottom=False)
    h2, _ = ax2.get_legend_handles_labels()
    ax2.legend(handles=h2 + [Line2D([], [], color="#7b3294", lw=1.2, ls="-.",
                                    label=f"closest approach, t = {t_ca:,.0f} s"), *zone],
               loc="lower left", fontsize=8.5, framealpha=0.9)
    ax2.set_title("Separation and thrust over the episode")
    ax3.step(t, mag, where="pre", color=THRUST_COLOR, lw=1.3, label="|action| per step")
    ax3.fill_between(t, mag, step="pre", color=THRUST_COLOR, alpha=0.25)
    ax3.set_ylim(0, max(1.05, float(mag.max()) * 1.15 if len(mag) else 1.05))
    ax3.set_ylabel("thrust |action|\n(1 = a_max per axis)")
    if not np.any(mag > 0):
        ax3.text(0.5, 0.5, "no thrust: the controller coasts", transform=ax3.transAxes,
                 ha="center", va="center", color="0.35")
    ax3.set_xlabel("time since episode start (s)")
    ax3.legend(loc="upper right", fontsize=8.5)
    fig.suptitle(f"{title}: {display_name(key)}, episode {ep}, outcome {row['outcome']}, "
                 f"closest approach {fmt_m(d_ca)}, Δv {row['delta_v_mps']:,.2f} m/s",
                 fontsize=13, y=0.97)
    return fig


PICK_COLS = ("outcome", "success", "min_distance_m", "delta_v_mps")


def draw_avoidance_sample(ctx: FigureContext) -> plt.Figure:
    if missing := ctx.missing_episode_columns("avoidance_sample", PICK_COLS):
        return placeholder_figure("Avoidance sample",
                                  "episodes.parquet has no " + ", ".join(missing))
    return _encounter(ctx, "avoidance_sample", pick_avoidance_episode(ctx.episodes), "avoidance")


def draw_collision_sample(ctx: FigureContext) -> plt.Figure:
    if missing := ctx.missing_episode_columns("collision_sample", PICK_COLS):
        return placeholder_figure("Collision sample",
                                  "episodes.parquet has no " + ", ".join(missing))
    av = pick_avoidance_episode(ctx.episodes)
    pick = pick_collision_episode(ctx.episodes, av[1] if av else None)
    return _encounter(ctx, "collision_sample", pick, "collision")
