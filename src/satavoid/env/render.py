"""`rgb_array` frames of an encounter, for `SatAvoidEnv(render_mode="rgb_array")`.

Everything is drawn in the agent's RTN frame (R radial, T along-track, N cross-track) centred
on the agent, from the truth state (what the collision check judges; with
env.knowledge: estimated the controller saw estimates):

- panel 1, in-plane (T horizontal, R up) and panel 2, cross-track (T horizontal, N up): the
  other objects (grey), the top threat (red) with the track it has flown since the reset and
  its straight-line path to the projected closest approach (dashed), the agent's nominal
  slot (square) and the commanded thrust (blue arrow, full length = full throttle);
- panel 3, the encounter plane (perpendicular to the threat's relative velocity, the agent
  at its centre): the collision circle of radius r_eff and the threat's projected miss point
  at closest approach, with its history since the reset (a dodge moves it out of the
  circle);
- a text line: time, step, delta-v (episode and last step), fuel, the threat's distance,
  projected miss and time to closest approach, and the outcome.

The top threat is the object that will come or is closest: for objects approaching (closest
approach within env.threat_horizon_s) their projected miss, for the others their distance,
the smallest of these; so an object that has just passed (or hit) stays in view until it is
farther away than the next one will come.

Matplotlib's Agg canvas only (no screen, no pyplot state), one figure per renderer reused
frame after frame: the artists' data change, nothing is rebuilt. A frame is a fixed
(HEIGHT_PX, WIDTH_PX, 3) uint8 array. Nothing here is imported or recorded unless the env
was made with a render_mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from satavoid.astro.dynamics import rtn_basis
from satavoid.env.core import OUTCOMES, approaching

WIDTH_PX = 960
HEIGHT_PX = 384
DPI = 96
THREAT_COLOR = "#c62828"
AGENT_COLOR = "#1565c0"
OTHER_COLOR = "#9e9e9e"


class EncounterTrace:
    """What a frame needs from the past: per step since the reset, every debris slot's
    position and velocity relative to the agent, in the agent's RTN frame of that step."""

    def __init__(self):
        self.rel_r: list[np.ndarray] = []
        self.rel_v: list[np.ndarray] = []

    def clear(self) -> None:
        self.rel_r.clear()
        self.rel_v.clear()

    def record(self, core, slot: int = 0) -> None:
        rel_r, rel_v = core.true_relative()
        basis = rtn_basis(core.agent_r[slot], core.agent_v[slot])
        self.rel_r.append(rel_r[slot] @ basis.T)
        self.rel_v.append(rel_v[slot] @ basis.T)


@dataclass
class Scene:
    """One frame's content (SI units, RTN components)."""

    t_s: float
    step: int
    max_steps: int
    dv_cum_mps: float
    dv_step_mps: float
    fuel_kg: float
    outcome: str
    r_eff_m: float
    others_rtn_m: np.ndarray  # (k, 3) every other object
    nominal_rtn_m: np.ndarray  # (3,) the nominal slot relative to the agent
    thrust_rtn: np.ndarray  # (3,) last commanded throttle, RTN components, each in [-1, 1]
    threat: int  # debris slot of the top threat, -1 when there is no object
    threat_approaching: bool
    track_rtn_m: np.ndarray  # (s, 3) the threat's relative positions since the reset
    miss_track_rtn_m: np.ndarray  # (s, 3) its projected miss vector at each of those steps
    threat_r_rtn_m: np.ndarray  # (3,) now
    threat_v_rtn_mps: np.ndarray  # (3,) now
    tca_in_s: float  # time to the projected closest approach (0 if receding)
    miss_rtn_m: np.ndarray  # (3,) projected miss vector (threat minus agent at CA)
    d_min_episode_m: float  # closest approach to any object so far in the episode


def _miss(r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear closest approach (as the env's threat geometry): t* = max(-r.v/|v|^2, 0),
    m = r + v t*. r, v (..., 3)."""
    vv = np.maximum(np.sum(v * v, axis=-1), 1e-300)
    ts = np.maximum(-np.sum(r * v, axis=-1) / vv, 0.0)
    return ts, r + v * ts[..., None]


def encounter_scene(core, trace: EncounterTrace, last_action: np.ndarray | None = None,
                    dv_step_mps: float = 0.0, slot: int = 0) -> Scene:
    """The frame's content for episode `slot` of a BatchedCore (truth geometry);
    last_action: the clipped throttle of the last step (None: no step yet)."""
    p = core.params
    b = slot
    basis = rtn_basis(core.agent_r[b], core.agent_v[b])
    rel_r, rel_v, d, t_star, miss, _ = core.truth_geometry_full()
    mask = core.mask[b]
    rr = rel_r[b] @ basis.T
    rv = rel_v[b] @ basis.T
    appr = approaching(d[b:b + 1], t_star[b:b + 1], p.env.threat_horizon_s)[0]
    # the object that comes (projected miss) or is (distance) closest: a threat that has
    # just passed, or hit, stays in view until it is farther than the next one will come
    threat = int(np.argmin(np.where(appr, miss[b], d[b]))) if mask.any() else -1
    others = rr[mask & (np.arange(len(mask)) != threat)]
    a = np.zeros(3) if last_action is None else np.asarray(last_action, float)
    if p.physics.thrust_frame != "rtn":  # ECI throttle: shown in the agent's RTN
        a = basis @ a
    nominal = basis @ (core.nominal_r[b] - core.agent_r[b])
    if threat >= 0 and trace.rel_r:
        track = np.array([x[threat] for x in trace.rel_r])
        vel = np.array([x[threat] for x in trace.rel_v])
        _, miss_track = _miss(track, vel)
    else:
        track = miss_track = np.zeros((0, 3))
    if threat >= 0:
        r_now, v_now = rr[threat], rv[threat]
        ts, m = _miss(r_now, v_now)
        ts = float(ts)
    else:
        r_now = v_now = m = np.zeros(3)
        ts = 0.0
    return Scene(
        t_s=float(core.t[b]), step=int(core.steps[b]), max_steps=int(p.env.max_steps),
        dv_cum_mps=float(core.dv_cum[b]),
        dv_step_mps=float(dv_step_mps),
        fuel_kg=float(core.fuel[b]), outcome=OUTCOMES[int(core.outcome[b])],
        r_eff_m=float(core.r_eff[b]), others_rtn_m=others, nominal_rtn_m=nominal,
        thrust_rtn=a, threat=threat, threat_approaching=bool(threat >= 0 and appr[threat]),
        track_rtn_m=track, miss_track_rtn_m=miss_track, threat_r_rtn_m=r_now,
        threat_v_rtn_mps=v_now, tca_in_s=ts, miss_rtn_m=m,
        d_min_episode_m=float(core.d_min_ep[b]),
    )


def _fmt_m(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.0f} m" if abs(x) < 1000 else f"{x / 1000:.1f} km"


def _nice(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k at or above x."""
    x = max(float(x), 1e-9)
    e = 10.0 ** math.floor(math.log10(x))
    for f in (1.0, 2.0, 5.0, 10.0):
        if f * e >= x * (1 - 1e-12):
            return f * e
    return 10.0 * e  # pragma: no cover


def _zoom(current: float | None, needed: float) -> float:
    """An axis half-width for content reaching `needed`: kept while the content fits and
    reaches beyond a third of it, else the 1-2-5 step that fits (a redraw of the frame's
    background, the costly part of a frame, only then)."""
    if current is not None and current / 3.0 < needed <= current:
        return current
    return _nice(needed)


def _plane_basis(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axes of the encounter plane (perpendicular to v): x toward +N (else +T) projected
    into the plane, y = v_hat x x."""
    n = np.linalg.norm(v)
    if n == 0:
        return np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    vh = v / n
    for ref in (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])):
        x = ref - vh * (ref @ vh)
        if np.linalg.norm(x) > 1e-3:
            x /= np.linalg.norm(x)
            return x, np.cross(vh, x)
    return np.array([1.0, 0.0, 0.0]), np.cross(vh, [1.0, 0.0, 0.0])  # pragma: no cover


class EncounterRenderer:
    """One reusable Agg figure; `frame(scene)` -> (HEIGHT_PX, WIDTH_PX, 3) uint8."""

    def __init__(self, width_px: int = WIDTH_PX, height_px: int = HEIGHT_PX, dpi: int = DPI):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, FancyArrowPatch
        from matplotlib.ticker import EngFormatter, MaxNLocator

        self.shape = (int(height_px), int(width_px), 3)
        self.fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi,
                          facecolor="white")
        self.canvas = FigureCanvasAgg(self.fig)
        gs = self.fig.add_gridspec(1, 3, left=0.055, right=0.985, bottom=0.13, top=0.80,
                                   wspace=0.33)
        self.ax_rt = self.fig.add_subplot(gs[0, 0])
        self.ax_nt = self.fig.add_subplot(gs[0, 1])
        self.ax_ep = self.fig.add_subplot(gs[0, 2])
        self.text = self.fig.text(0.5, 0.955, "", ha="center", va="center", fontsize=9.5,
                                  family="monospace")
        self.subtext = self.fig.text(0.5, 0.885, "", ha="center", va="center", fontsize=9)
        self._views = []
        for ax, (i, j), title in ((self.ax_rt, (1, 0), "in-plane: T (along-track) vs R"),
                                  (self.ax_nt, (1, 2), "cross-track: T vs N")):
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("T [km]", fontsize=8)
            ax.set_ylabel("R [km]" if j == 0 else "N [km]", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.set_aspect("equal", adjustable="box")
            ax.axhline(0, color="#e0e0e0", lw=0.6, zorder=0)
            ax.axvline(0, color="#e0e0e0", lw=0.6, zorder=0)
            others = ax.scatter([], [], s=6, c=OTHER_COLOR, zorder=1)
            (track,) = ax.plot([], [], "-", color=THREAT_COLOR, lw=1.2, alpha=0.6, zorder=2)
            (ahead,) = ax.plot([], [], "--", color=THREAT_COLOR, lw=1.0, zorder=2)
            (now,) = ax.plot([], [], "o", color=THREAT_COLOR, ms=5, zorder=4)
            (ca,) = ax.plot([], [], "x", color=THREAT_COLOR, ms=7, mew=1.5, zorder=4)
            (nominal,) = ax.plot([], [], "s", mfc="none", mec="#2e7d32", ms=6, zorder=3)
            agent = ax.plot([0], [0], "^", color=AGENT_COLOR, ms=7, zorder=5)[0]
            arrow = FancyArrowPatch((0, 0), (0, 0), arrowstyle="-|>", mutation_scale=12,
                                    color=AGENT_COLOR, lw=1.6, zorder=6)
            ax.add_patch(arrow)
            self._views.append(dict(ax=ax, axes=(i, j), others=others, track=track,
                                    ahead=ahead, now=now, ca=ca, nominal=nominal,
                                    arrow=arrow, agent=agent))
        ax = self.ax_ep
        ax.set_title("encounter plane (\u22a5 relative velocity v)", fontsize=9)
        ax.set_xlabel("x: +N projected into the plane", fontsize=8)
        ax.set_ylabel("y = v\u0302 \u00d7 x", fontsize=8)
        ax.tick_params(labelsize=7)
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MaxNLocator(5, symmetric=True))
            axis.set_major_formatter(EngFormatter(unit="m", sep=" "))
        ax.set_aspect("equal", adjustable="box")
        ax.axhline(0, color="#e0e0e0", lw=0.6, zorder=0)
        ax.axvline(0, color="#e0e0e0", lw=0.6, zorder=0)
        self.circle = Circle((0, 0), 1.0, fc="#ffcdd2", ec=THREAT_COLOR, lw=1.0, zorder=1)
        ax.add_patch(self.circle)
        self.ep_agent = ax.plot([0], [0], "^", color=AGENT_COLOR, ms=6, zorder=5)[0]
        (self.ep_track,) = ax.plot([], [], "-", color=THREAT_COLOR, lw=1.0, alpha=0.6, zorder=2)
        (self.ep_now,) = ax.plot([], [], "x", color=THREAT_COLOR, ms=8, mew=1.8, zorder=4)
        self.ep_note = ax.text(0.03, 0.96, "", transform=ax.transAxes, fontsize=8, va="top")
        self.legend = self.fig.legend(
            handles=[self._views[0]["now"], self._views[0]["ca"], self._views[0]["others"],
                     self._views[0]["nominal"], self._views[0]["arrow"], self.circle],
            labels=["top threat", "its closest approach", "other objects", "nominal slot",
                    "thrust", "r_eff"],
            loc="lower center", ncol=6, fontsize=7.5, frameon=False,
            bbox_to_anchor=(0.5, 0.0))
        self._lim = [None, None, None]
        # what changes from frame to frame is drawn over a saved background (blitting);
        # the background (axes, ticks, legend) is redrawn only when an axis range changes
        self._animated = [self.text, self.subtext, self.circle, self.ep_track, self.ep_now,
                          self.ep_note]
        for view in self._views:
            self._animated += [view[k] for k in ("others", "track", "ahead", "now", "ca",
                                                 "nominal", "arrow", "agent")]
        self._animated.append(self.ep_agent)  # drawn in this order: the agent on top
        for art in self._animated:
            art.set_animated(True)
        self._background = None

    def close(self) -> None:
        self._background = None
        self.fig.clear()

    @staticmethod
    def _set_lim(ax, half: float) -> None:
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)

    def frame(self, s: Scene) -> np.ndarray:
        km = 1e-3
        threat = s.threat >= 0
        # wide views: zoom with the threat (in 1-2-5 steps, see _zoom)
        pts = [s.threat_r_rtn_m, s.nominal_rtn_m]
        if threat:
            pts.append(s.threat_r_rtn_m + s.threat_v_rtn_mps * s.tca_in_s)
        half = _zoom(self._lim[0], max(float(np.max(np.abs(np.stack(pts)))) * km * 1.2, 1.0))
        for k, view in enumerate(self._views):
            ax = view["ax"]
            i, j = view["axes"]
            if self._lim[k] != half:
                self._set_lim(ax, half)
                self._lim[k] = half
                self._background = None
            view["others"].set_offsets(s.others_rtn_m[:, [i, j]] * km if len(s.others_rtn_m)
                                       else np.zeros((0, 2)))
            if threat:
                tr = s.track_rtn_m
                view["track"].set_data(tr[:, i] * km, tr[:, j] * km)
                ca = s.threat_r_rtn_m + s.threat_v_rtn_mps * s.tca_in_s
                line = np.stack([s.threat_r_rtn_m, ca]) * km
                view["ahead"].set_data(line[:, i], line[:, j])
                view["now"].set_data([s.threat_r_rtn_m[i] * km], [s.threat_r_rtn_m[j] * km])
                view["ca"].set_data([ca[i] * km], [ca[j] * km])
            else:
                for name in ("track", "ahead", "now", "ca"):
                    view[name].set_data([], [])
            view["nominal"].set_data([s.nominal_rtn_m[i] * km], [s.nominal_rtn_m[j] * km])
            a = np.clip(s.thrust_rtn, -1.0, 1.0) * 0.4 * half
            view["arrow"].set_positions((0.0, 0.0), (a[i], a[j]))
        # encounter plane
        r_eff = s.r_eff_m
        self.circle.set_radius(r_eff)
        if threat and s.threat_approaching:
            ex, ey = _plane_basis(s.threat_v_rtn_mps)
            hist = s.miss_track_rtn_m
            hx, hy = hist @ ex, hist @ ey
            mx, my = float(s.miss_rtn_m @ ex), float(s.miss_rtn_m @ ey)
            self.ep_track.set_data(hx, hy)
            self.ep_now.set_data([mx], [my])
            reach = max(math.hypot(mx, my), 3.0 * r_eff)
            note = (f"projected miss {_fmt_m(float(np.linalg.norm(s.miss_rtn_m)))}\n"
                    f"r_eff {_fmt_m(r_eff)}, CA in {s.tca_in_s:.0f} s")
        elif threat:  # passed (or beyond the horizon): where its projected miss went
            ex, ey = _plane_basis(s.threat_v_rtn_mps)
            hist = s.miss_track_rtn_m
            self.ep_track.set_data(hist @ ex, hist @ ey)
            self.ep_now.set_data([], [])
            reach = max(3.0 * r_eff, float(np.max(np.hypot(hist @ ex, hist @ ey),
                                                  initial=0.0)))
            where = "receding" if s.tca_in_s <= 0 else "not within the horizon"
            note = (f"{where}, {_fmt_m(float(np.linalg.norm(s.threat_r_rtn_m)))} away\n"
                    f"episode's closest approach {_fmt_m(s.d_min_episode_m)}")
        else:
            self.ep_track.set_data([], [])
            self.ep_now.set_data([], [])
            reach = 3.0 * r_eff
            note = "no debris"
        if s.outcome == "collision":
            note += "\nCOLLISION"
        half_ep = _zoom(self._lim[2], reach * 1.2)
        if self._lim[2] != half_ep:
            self._set_lim(self.ax_ep, half_ep)
            self._lim[2] = half_ep
            self._background = None
        self.ep_note.set_text(note)
        # text lines
        self.text.set_text(
            f"t = {s.t_s:7.0f} s   step {s.step:4d}/{s.max_steps}   "
            f"\u0394v {s.dv_cum_mps:.3f} m/s (last step {s.dv_step_mps:.3f})   "
            f"fuel {s.fuel_kg:.1f} kg   {s.outcome}")
        if threat:
            d = float(np.linalg.norm(s.threat_r_rtn_m))
            speed = float(np.linalg.norm(s.threat_v_rtn_mps))
            miss = _fmt_m(float(np.linalg.norm(s.miss_rtn_m)))
            if s.threat_approaching:
                state = f"closest approach in {s.tca_in_s:.0f} s, miss {miss}"
            elif s.tca_in_s > 0:
                state = f"closest approach beyond the threat horizon ({s.tca_in_s:.0f} s)"
            else:
                state = "receding"
            self.subtext.set_text(f"top threat: debris {s.threat}, {_fmt_m(d)} away at "
                                  f"{speed:.1f} m/s, {state};  {len(s.others_rtn_m)} other "
                                  f"objects")
        else:
            self.subtext.set_text("no debris in this scenario")
        if self._background is None:
            self.canvas.draw()  # everything but the animated artists
            self._background = self.canvas.copy_from_bbox(self.fig.bbox)
        else:
            self.canvas.restore_region(self._background)
        for art in self._animated:
            self.fig.draw_artist(art)
        buf = np.asarray(self.canvas.buffer_rgba())
        out = np.ascontiguousarray(buf[..., :3])
        if out.shape != self.shape:  # pragma: no cover - a figure size / dpi mismatch
            raise RuntimeError(f"rendered frame has shape {out.shape}, expected {self.shape}")
        return out


__all__ = ["EncounterRenderer", "EncounterTrace", "Scene", "encounter_scene", "WIDTH_PX",
           "HEIGHT_PX"]
