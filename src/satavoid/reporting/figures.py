"""Report figures (seaborn on matplotlib's Agg backend), PNG + SVG each.

Per-step figures read the telemetry dataset one controller at a time and only the columns
they need (never the whole dataset), and aggregate per controller over episodes. Every
figure function appends what it had to leave out to `ctx.notes` and never raises for a
missing controller or optional input: it draws what it has, or a placeholder saying why.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from satavoid.astro.dynamics import rtn_basis  # noqa: E402
from satavoid.config import Params  # noqa: E402
from satavoid.evaluation.metrics import wilson_interval  # noqa: E402
from satavoid.reporting.tables import display_name, order_controllers  # noqa: E402

FIGURES = ("success_collision_rates", "cumulative_dv", "min_distance", "reward_dv_kde",
           "trajectories", "avoidance_sample", "collision_sample", "dv_vs_bound",
           "training_curves")

_CB = sns.color_palette("colorblind", 10)
COLORS: dict[str, Any] = {"ppo": _CB[0], "dqn": _CB[1], "rule_based": _CB[2],
                          "impulsive": "#8c564b", "no_action": _CB[7], "optimal": _CB[4]}
SUCCESS_COLOR = _CB[2]
COLLISION_COLOR = _CB[3]
AGENT_COLOR = "#1a9641"  # the paper's green agent
DEBRIS_COLOR = "#e6b800"  # the paper's yellow debris
THRUST_COLOR = "#f07c00"  # the paper's orange thrust vector
HIT_COLOR = "#d7191c"  # the paper's red collision marker


def color(key: str) -> Any:
    return COLORS.get(key, _CB[5])


# --------------------------------------------------------------------------- telemetry
class Telemetry:
    """The hive-partitioned telemetry dataset, read one controller partition at a time."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def controllers(self) -> list[str]:
        if not self.root.is_dir():
            return []
        keys = [p.name.split("=", 1)[1] for p in self.root.glob("controller=*")
                if p.is_dir() and any(p.rglob("*.parquet"))]
        return order_controllers(keys)

    def read(self, key: str, columns: Sequence[str],
             episodes: Iterable[int] | None = None) -> pd.DataFrame:
        import pyarrow.compute as pc
        import pyarrow.dataset as ds

        dataset = ds.dataset(self.root / f"controller={key}", format="parquet")
        filt = None
        if episodes is not None:
            filt = pc.field("episode").isin([int(e) for e in episodes])
        return dataset.to_table(columns=list(columns), filter=filt).to_pandas()


@dataclass
class StepStats:
    """Per-step statistics over episodes (episodes that ended early hold their last value)."""

    step: np.ndarray
    mean: np.ndarray
    q25: np.ndarray
    median: np.ndarray
    q75: np.ndarray
    episodes: int

    def padded(self, n: int) -> StepStats:
        if len(self.step) >= n:
            return self
        extra = n - len(self.step)

        def pad(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a, np.full(extra, a[-1])])

        return StepStats(np.arange(1, n + 1), pad(self.mean), pad(self.q25), pad(self.median),
                         pad(self.q75), self.episodes)


def _held_matrix(episode: np.ndarray, step: np.ndarray, value: np.ndarray) -> np.ndarray:
    """episodes x steps matrix, each row forward-filled past the episode's last step."""
    uniq, inv = np.unique(episode, return_inverse=True)
    n_steps = int(step.max())
    m = np.full((len(uniq), n_steps), np.nan)
    m[inv, step.astype(np.int64) - 1] = value
    idx = np.where(~np.isnan(m), np.arange(n_steps)[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    return m[np.arange(len(uniq))[:, None], idx]


def step_stats(tel: Telemetry, key: str, columns: Sequence[str]) -> dict[str, StepStats]:
    df = tel.read(key, ["episode", "step", *columns])
    out: dict[str, StepStats] = {}
    if df.empty:
        return out
    ep = df["episode"].to_numpy()
    st = df["step"].to_numpy()
    for col in columns:
        m = _held_matrix(ep, st, df[col].to_numpy(dtype=float))
        with np.errstate(all="ignore"):
            q = np.nanquantile(m, [0.25, 0.5, 0.75], axis=0)
            mean = np.nanmean(m, axis=0)
        out[col] = StepStats(np.arange(1, m.shape[1] + 1), mean, q[0], q[1], q[2], m.shape[0])
    return out


# --------------------------------------------------------------------------- context
@dataclass
class FigureContext:
    params: Params
    out_dir: Path
    metrics: dict[str, dict[str, Any]]
    episodes: pd.DataFrame
    telemetry: Telemetry
    models_dir: Path
    plots_dir: Path | None = None
    notes: list[str] = field(default_factory=list)
    _stats: dict[str, dict[str, StepStats]] | None = None

    @property
    def dpi(self) -> int:
        return self.params.report.dpi

    @property
    def dt(self) -> float:
        return self.params.physics.control_interval_s

    @property
    def r_eff(self) -> float:
        return self.params.scenario.r_eff_m

    @property
    def d_safe(self) -> float:
        return self.r_eff + self.params.reward.safety_buffer_m

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def episode_controllers(self) -> list[str]:
        if self.episodes.empty:
            return []
        return order_controllers(self.episodes["controller"].astype(str).unique())

    def stats(self) -> dict[str, dict[str, StepStats]]:
        """dv_cum_mps and d_min_episode_m per step, per controller (read once)."""
        if self._stats is None:
            self._stats = {}
            for key in self.telemetry.controllers():
                try:
                    s = step_stats(self.telemetry, key, ["dv_cum_mps", "d_min_episode_m"])
                except Exception as err:  # a broken partition must not sink the report
                    self.note(f"telemetry of {display_name(key)} unreadable ({err}); "
                              "left out of the per-step figures.")
                    continue
                if s:
                    self._stats[key] = s
            if self._stats:
                n = max(len(s["dv_cum_mps"].step) for s in self._stats.values())
                self._stats = {k: {c: v.padded(n) for c, v in s.items()}
                               for k, s in self._stats.items()}
        return self._stats


def save(fig: plt.Figure, out_dir: Path, name: str, dpi: int) -> list[Path]:
    """PNG (at `dpi`) and SVG, each written to a temporary file and renamed into place."""
    out_dir.mkdir(parents=True, exist_ok=True)
    # one layout pass for the tight bounding box, shared by both formats (saves a draw each)
    fig.canvas.draw()
    bbox = fig.get_tightbbox(fig.canvas.get_renderer()).padded(0.25)
    paths = []
    for ext in ("png", "svg"):
        path = out_dir / f"{name}.{ext}"
        tmp = out_dir / f".{name}.{ext}.tmp"
        meta = {"Date": None} if ext == "svg" else None
        try:
            fig.savefig(tmp, format=ext, dpi=dpi, bbox_inches=bbox, metadata=meta)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        paths.append(path)
    plt.close(fig)
    return paths


def _placeholder(ax: plt.Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=11,
            color="0.35", wrap=True,
            bbox={"boxstyle": "round", "facecolor": "0.96", "edgecolor": "0.7"})
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)


def _placeholder_figure(ctx: FigureContext, name: str, title: str, text: str) -> list[Path]:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.set_title(title)
    _placeholder(ax, text)
    ax.set_xlabel("(no data)")
    ax.set_ylabel("(no data)")
    ax.legend(handles=[Patch(facecolor="0.96", edgecolor="0.7", label="placeholder: no data")],
              loc="lower right")
    return save(fig, ctx.out_dir, name, ctx.dpi)


def _write_plot_csv(ctx: FigureContext, rel: str, df: pd.DataFrame) -> None:
    if ctx.plots_dir is None:
        return
    from satavoid.reporting.tables import atomic_write_csv

    atomic_write_csv(df, ctx.plots_dir / rel)


def _fmt_m(x: float) -> str:
    return f"{x / 1000:,.1f} km" if x >= 10_000 else f"{x:,.0f} m"


# --------------------------------------------------------------------------- figures
def success_collision_rates(ctx: FigureContext) -> list[Path]:
    keys = order_controllers(ctx.metrics)
    if not keys:
        return _placeholder_figure(ctx, "success_collision_rates", "Success and collision rates",
                                   "no controller in metrics.json")
    succ, coll, s_err, c_err, ns = [], [], [], [], []
    for k in keys:
        m = ctx.metrics[k]
        n = float(m.get("episodes") or 0)
        s = float(m["success_rate"])
        ci = m.get("success_rate_ci95")
        lo, hi = (float(ci[0]), float(ci[1])) if ci else wilson_interval(int(round(s * n)), int(n))
        succ.append(s)
        coll.append(float(m.get("collision_rate", 1 - s)))
        s_err.append((s - lo, hi - s))
        c = coll[-1]
        c_err.append((c - (1 - hi), (1 - lo) - c))  # Wilson interval of 1 - p
        ns.append(int(n))
    x = np.arange(len(keys))
    w = 0.38
    fig, ax = plt.subplots(figsize=(max(7.5, 1.5 * len(keys) + 3), 5))
    for off, vals, errs, col, lab in ((-w / 2, succ, s_err, SUCCESS_COLOR,
                                       "success (no collision)"),
                                      (w / 2, coll, c_err, COLLISION_COLOR, "collision")):
        v = 100 * np.array(vals)
        e = 100 * np.clip(np.array(errs).T, 0, None)
        ax.bar(x + off, v, w, color=col, label=lab, edgecolor="white")
        ax.errorbar(x + off, v, yerr=e, fmt="none", ecolor="0.15", capsize=4, lw=1.2)
        for xi, vi, ei in zip(x + off, v, e[1]):
            ax.text(xi, vi + ei + 1.5, f"{vi:.1f}%", ha="center", va="bottom", fontsize=8.5)
    ax.set_xticks(x, [display_name(k) for k in keys])
    ax.set_ylim(0, 118)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("share of evaluation episodes (%)")
    ax.set_xlabel("controller")
    n_text = f"{ns[0]:,} episodes each" if len(set(ns)) == 1 else "episodes: " + ", ".join(
        f"{display_name(k)} {n:,}" for k, n in zip(keys, ns))
    ax.set_title(f"Success and collision rates ({n_text})")
    handles, labels = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color="0.15", marker="_", markersize=10, lw=1.2))
    labels.append("Wilson 95% CI")
    ax.legend(handles, labels, loc="upper center", ncol=3, frameon=True)
    _write_plot_csv(ctx, "success.csv", pd.DataFrame({
        "controller": keys, "name": [display_name(k) for k in keys],
        "success_rate": succ, "collision_rate": coll,
        "success_ci95_lo": [s - e[0] for s, e in zip(succ, s_err)],
        "success_ci95_hi": [s + e[1] for s, e in zip(succ, s_err)],
    }))
    return save(fig, ctx.out_dir, "success_collision_rates", ctx.dpi)


def cumulative_dv(ctx: FigureContext) -> list[Path]:
    stats = ctx.stats()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(14, 5.5), gridspec_kw={"width_ratios": [1.6, 1]})
    if stats:
        rows = []
        for key, s in stats.items():
            st = s["dv_cum_mps"]
            t = st.step * ctx.dt
            ax1.plot(t, st.mean, color=color(key), lw=2, label=display_name(key))
            ax1.fill_between(t, st.q25, st.q75, color=color(key), alpha=0.18, lw=0)
            rows.append(pd.DataFrame({"step": st.step, "t_s": t, "controller": key,
                                      "dv_mean_mps": st.mean, "dv_q25_mps": st.q25,
                                      "dv_q75_mps": st.q75}))
            _write_plot_csv(ctx, f"cumulative_dv/{key}.csv", rows[-1].drop(columns="controller"))
        _write_plot_csv(ctx, "cumulative_dv.csv", pd.concat(rows, ignore_index=True))
        handles, labels = ax1.get_legend_handles_labels()
        handles.append(Patch(facecolor="0.5", alpha=0.3))
        labels.append("interquartile range")
        ax1.legend(handles, labels, loc="upper left", fontsize=9)
        ax1.set_xlim(0, None)
        ax1.set_ylim(0, None)
    else:
        _placeholder(ax1, "no telemetry: per-step cumulative Δv unavailable")
    ax1.set_xlabel(f"time since episode start (s; control step = {ctx.dt:g} s)")
    ax1.set_ylabel("cumulative Δv (m/s)")
    ax1.set_title("Mean cumulative Δv over time\n(ended episodes hold their final value)")

    keys = ctx.episode_controllers()
    ylabel = "Δv at episode end (m/s)"
    if keys:
        df = ctx.episodes.assign(name=ctx.episodes["controller"].astype(str).map(display_name))
        names = [display_name(k) for k in keys]
        pal = {display_name(k): color(k) for k in keys}
        sns.boxplot(data=df, x="name", y="delta_v_mps", hue="name", order=names,
                    hue_order=names, palette=pal, showfliers=False, ax=ax2, legend=False,
                    boxprops={"alpha": 0.55}, width=0.6)
        # the episodes as points, with a seeded jitter (seaborn's uses the global RNG)
        rng = np.random.default_rng(0)
        pos_of = {n: i for i, n in enumerate(names)}
        xs = df["name"].map(pos_of).to_numpy(float) + rng.uniform(-0.22, 0.22, len(df))
        ax2.scatter(xs, df["delta_v_mps"], s=5, color="0.2", alpha=0.5, lw=0, zorder=3,
                    rasterized=True)  # thousands of points: keep the SVG small
        top = float(df["delta_v_mps"].max()) if len(df) else 1.0
        if top > 0 and df["delta_v_mps"].gt(0).any():
            pos = df.loc[df["delta_v_mps"] > 0, "delta_v_mps"]
            if top / max(float(pos.min()), 1e-12) > 100:
                ax2.set_yscale("symlog", linthresh=max(float(pos.quantile(0.05)), 1e-3),
                               linscale=0.5)
                ylabel = "Δv at episode end (m/s, symmetric log)"
        ax2.set_ylim(0, top * 1.6 if top > 0 else 1.0)
        ax2.tick_params(axis="x", rotation=25)
        ax2.legend(handles=[Patch(facecolor="0.6", alpha=0.55,
                                  label="box: quartiles; whiskers: 1.5 IQR"),
                            Line2D([], [], marker="o", ls="", color="0.2", markersize=3,
                                   label="episodes")], loc="upper right", fontsize=8.5)
    else:
        _placeholder(ax2, "no episodes")
    ax2.set_xlabel("controller")
    ax2.set_ylabel(ylabel)
    ax2.set_title("Distribution of total Δv per episode")
    fig.suptitle("Cumulative delta-v", fontsize=14)
    fig.tight_layout()
    return save(fig, ctx.out_dir, "cumulative_dv", ctx.dpi)


def _danger_zone(ax: plt.Axes, r_eff: float, d_safe: float, floor: float) -> list[Any]:
    ax.axhspan(floor, r_eff, color=HIT_COLOR, alpha=0.13, lw=0)
    ax.axhspan(r_eff, d_safe, color=THRUST_COLOR, alpha=0.10, lw=0)
    ax.axhline(r_eff, color=HIT_COLOR, lw=1, ls="--")
    ax.axhline(d_safe, color=THRUST_COLOR, lw=1, ls="--")
    return [Patch(facecolor=HIT_COLOR, alpha=0.3, label=f"collision: d < r_eff = {r_eff:,.0f} m"),
            Patch(facecolor=THRUST_COLOR, alpha=0.25,
                  label=f"danger zone: d < d_safe = {d_safe:,.0f} m")]


def min_distance(ctx: FigureContext) -> list[Path]:
    stats = ctx.stats()
    if not stats:
        return _placeholder_figure(ctx, "min_distance", "Minimum distance over time",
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
    for ax, (title, ks) in zip(axes[0], panels):
        zone = _danger_zone(ax, ctx.r_eff, ctx.d_safe, floor)
        for key in ks:
            st = stats[key]["d_min_episode_m"]
            t = st.step * ctx.dt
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
        ax.set_xlim(0, None)
        ax.set_xlabel(f"time since episode start (s; control step = {ctx.dt:g} s)")
        ax.set_title(title)
    axes[0][0].set_ylabel("running minimum distance to any debris (m, log)")
    handles = [Line2D([], [], color=color(k), lw=2, label=f"{display_name(k)} (mean)")
               for k in keys]
    handles += [Patch(facecolor="0.5", alpha=0.3, label="interquartile range"), *zone]
    fig.suptitle("Minimum distance over time (ended episodes hold their last value)",
                 fontsize=13)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=min(5, len(handles)), fontsize=9.5,
               bbox_to_anchor=(0.5, 0.0))
    if rows:
        allrows = pd.concat(rows, ignore_index=True)
        _write_plot_csv(ctx, "min_distance.csv", allrows)
        for key, g in allrows.groupby("controller", sort=False):
            _write_plot_csv(ctx, f"min_distance/{key}.csv", g.drop(columns="controller"))
    return save(fig, ctx.out_dir, "min_distance", ctx.dpi)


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


def reward_dv_kde(ctx: FigureContext) -> list[Path]:
    keys = ctx.episode_controllers()
    if not keys:
        return _placeholder_figure(ctx, "reward_dv_kde", "Reward vs delta-v", "no episodes")
    fig = plt.figure(figsize=(10, 8.5))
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
    from matplotlib.ticker import EngFormatter

    ax.yaxis.set_major_formatter(EngFormatter(sep=""))
    xmax = float(ctx.episodes["delta_v_mps"].max())
    ax.set_xlim(left=-0.02 * xmax if xmax > 0 else -1.0)
    ax.set_xlabel("episode Δv (m/s)")
    ax.set_ylabel("episode reward (evaluation coefficients)")
    ax.legend(handles=handles, loc="best", fontsize=9, frameon=True)
    axx.set_ylabel("density\n(peak = 1)")
    axy.set_xlabel("density\n(peak = 1)")
    axx.tick_params(labelbottom=False)
    axy.tick_params(labelleft=False)
    axx.set_ylim(0, 1.1)
    axy.set_xlim(0, 1.1)
    axx.set_yticks([])
    axy.set_xticks([])
    axx.set_title("Episode reward vs delta-v: joint KDE per controller (marginals on the edges)")
    return save(fig, ctx.out_dir, "reward_dv_kde", ctx.dpi)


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
    spread = sub.groupby("episode")["success"].agg(lambda s: s.nunique()).sort_index()
    chosen = list(spread[spread > 1].index[:n])
    chosen += [e for e in common if e not in chosen][: n - len(chosen)]
    return sorted(int(e) for e in chosen)


def _set_equal_3d(ax: Any, pts: np.ndarray, equal: bool = True) -> None:
    """Limits around `pts`: one scale for all axes (equal) or each axis its own."""
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, 1e-9) * 1.08
    if equal:
        half[:] = half.max()
    else:  # keep small offsets visible, but no axis below 5% of the largest
        half = np.maximum(half, 0.05 * half.max())
    ax.set_xlim(c[0] - half[0], c[0] + half[0])
    ax.set_ylim(c[1] - half[1], c[1] + half[1])
    ax.set_zlim(c[2] - half[2], c[2] + half[2])
    ax.set_box_aspect((1, 1, 1))


def trajectories(ctx: FigureContext) -> list[Path]:
    keys = [k for k in ctx.telemetry.controllers() if k in set(ctx.episode_controllers())]
    eps = _sample_episodes(ctx, keys)
    if not keys or not eps:
        return _placeholder_figure(ctx, "trajectories", "Sample agent trajectories",
                                   "no telemetry for the evaluated episodes")
    cols = ["episode", "step", "r_x_m", "r_y_m", "r_z_m", "offset_r_m", "offset_t_m",
            "offset_n_m"]
    data = {k: ctx.telemetry.read(k, cols, eps) for k in keys}
    fig = plt.figure(figsize=(15, 7))
    ax1 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    styles = ["-", "--", ":", "-."]
    outcome = ctx.episodes.set_index(["controller", "episode"])["outcome"]
    # the Earth, for scale
    u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
    re = 6.378137  # 10^3 km
    ax1.plot_wireframe(re * np.cos(u) * np.sin(v), re * np.sin(u) * np.sin(v), re * np.cos(v),
                       color="0.7", lw=0.4)
    eci_pts = [np.zeros(3)]
    ring_r = None
    rtn_pts = [np.zeros(3)]
    for key in keys:
        df = data[key]
        for i, ep in enumerate(eps):
            g = df[df["episode"] == ep].sort_values("step")
            if g.empty:
                continue
            ls = styles[i % len(styles)]
            r = g[["r_x_m", "r_y_m", "r_z_m"]].to_numpy() / 1e6
            o = g[["offset_t_m", "offset_r_m", "offset_n_m"]].to_numpy() / 1000
            o = np.vstack([np.zeros(3), o])
            ax1.plot(r[:, 0], r[:, 1], r[:, 2], color=color(key), ls=ls, lw=2.5)
            ax2.plot(o[:, 0], o[:, 1], o[:, 2], color=color(key), ls=ls, lw=1.6)
            hit = outcome.get((key, ep)) == "collision"
            ax2.scatter(*o[-1], color=HIT_COLOR if hit else color(key), marker="x" if hit else "o",
                        s=40 if hit else 14)
            eci_pts.append(r)
            rtn_pts.append(o)
            ax1.scatter(*r[0], color="black", s=14, depthshade=False)
            ring_r = float(np.linalg.norm(r[0]))
    eci = np.vstack(eci_pts)
    if ring_r is not None:  # the orbit ring through the first sample, for context
        th = np.linspace(0, 2 * np.pi, 361)
        ax1.plot(ring_r * np.cos(th), ring_r * np.sin(th), 0 * th, color="0.55", lw=0.7,
                 ls=(0, (4, 3)))
        eci = np.vstack([eci, [[ring_r, ring_r, ring_r * 0.3], [-ring_r, -ring_r, -ring_r * 0.3]]])
    _set_equal_3d(ax1, eci)
    ax1.view_init(elev=28, azim=-60)
    ax1.set_box_aspect((1, 1, 1), zoom=0.85)
    ax2.set_box_aspect((1, 1, 1), zoom=0.85)
    from matplotlib.ticker import MaxNLocator

    for axis in (ax1.xaxis, ax1.yaxis, ax1.zaxis, ax2.xaxis, ax2.yaxis, ax2.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax1.set_xlabel("x (10³ km)")
    ax1.set_ylabel("y (10³ km)")
    ax1.set_zlabel("z (10³ km)")
    ax1.set_title("Inertial frame (ECI), with the Earth for scale")
    ax2.scatter(0, 0, 0, color="black", marker="P", s=60)
    _set_equal_3d(ax2, np.vstack(rtn_pts), equal=False)
    ax2.set_xlabel("along-track T (km)")
    ax2.set_ylabel("radial R (km)")
    ax2.set_zlabel("cross-track N (km)")
    ax2.set_title("Offset from the nominal (no-thrust) slot, RTN frame\n"
                  "(each axis scaled to the data)")
    handles = [Line2D([], [], color=color(k), lw=2, label=display_name(k)) for k in keys]
    handles += [Line2D([], [], color="0.3", ls=styles[i % len(styles)], label=f"episode {e}")
                for i, e in enumerate(eps)]
    handles += [Line2D([], [], color="0.55", ls=(0, (4, 3)), label="orbit ring (ECI)"),
                Line2D([], [], color="black", marker="P", ls="", label="nominal slot / start"),
                Line2D([], [], color=HIT_COLOR, marker="x", ls="", label="collision (end)"),
                Line2D([], [], color="0.3", marker="o", ls="", markersize=4,
                       label="episode end (no collision)")]
    fig.legend(handles=handles, loc="lower center", ncol=min(6, len(handles)), fontsize=9,
               bbox_to_anchor=(0.5, -0.04))
    fig.suptitle(f"Sample agent trajectories ({len(eps)} evaluation episodes, same scenarios "
                 "for every controller)", fontsize=13)
    fig.subplots_adjust(left=0.0, right=0.9, wspace=0.1)
    ax2.zaxis.labelpad = 4
    return save(fig, ctx.out_dir, "trajectories", ctx.dpi)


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
               ) -> list[Path]:
    title = "Avoidance sample" if kind == "avoidance" else "Collision sample"
    if pick is None:
        what = ("no successful episode" if kind == "avoidance" else "no collision")
        ctx.note(f"{name}: {what} in episodes.parquet; placeholder figure.")
        return _placeholder_figure(ctx, name, title, f"{what} among the evaluated episodes")
    key, ep = pick
    if key not in ctx.telemetry.controllers():
        ctx.note(f"{name}: no telemetry for {display_name(key)}; placeholder figure.")
        return _placeholder_figure(ctx, name, title,
                                   f"no telemetry for {display_name(key)} episode {ep}")
    g = ctx.telemetry.read(key, ["episode", *ENCOUNTER_COLS], [ep]).sort_values("step")
    if g.empty:
        return _placeholder_figure(ctx, name, title, f"episode {ep} missing from telemetry")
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
                   label=f"closest approach (d = {_fmt_m(d_ca)})", zorder=6)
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
    zone = _danger_zone(ax2, ctx.r_eff, ctx.d_safe, floor)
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
                 f"closest approach {_fmt_m(d_ca)}, Δv {row['delta_v_mps']:,.2f} m/s",
                 fontsize=13, y=0.97)
    return save(fig, ctx.out_dir, name, ctx.dpi)


def avoidance_sample(ctx: FigureContext) -> list[Path]:
    return _encounter(ctx, "avoidance_sample", pick_avoidance_episode(ctx.episodes), "avoidance")


def collision_sample(ctx: FigureContext) -> list[Path]:
    av = pick_avoidance_episode(ctx.episodes)
    pick = pick_collision_episode(ctx.episodes, av[1] if av else None)
    return _encounter(ctx, "collision_sample", pick, "collision")


def dv_vs_bound(ctx: FigureContext) -> list[Path]:
    keys = ctx.episode_controllers()
    if not keys:
        return _placeholder_figure(ctx, "dv_vs_bound", "Delta-v against its lower bound",
                                   "no episodes")
    df = ctx.episodes.copy()
    df["name"] = df["controller"].astype(str).map(display_name)
    ok = (df["delta_v_mps"] > 0) & (df["dv_bound_mps"] > 0)
    skipped = df[~ok].groupby("controller").size()
    pos = df[ok].assign(result=np.where(df.loc[ok, "success"].astype(bool), "no collision",
                                        "collision"))
    pos = pos.rename(columns={"name": "Controller", "result": "Episode outcome"})
    fig, ax = plt.subplots(figsize=(9.5, 7))
    if pos.empty:
        _placeholder(ax, "no episode with positive Δv and positive bound")
    else:
        names = [display_name(k) for k in keys if k in set(pos["controller"])]
        sns.scatterplot(data=pos, x="dv_bound_mps", y="delta_v_mps", hue="Controller",
                        hue_order=names, palette={display_name(k): color(k) for k in keys},
                        style="Episode outcome", style_order=["no collision", "collision"],
                        markers={"no collision": "o", "collision": "X"}, s=28, alpha=0.75,
                        ax=ax, edgecolor="none", rasterized=True)
        ax.set_xscale("log")
        ax.set_yscale("log")
        lo = float(min(pos["dv_bound_mps"].min(), pos["delta_v_mps"].min())) * 0.7
        hi = float(max(pos["dv_bound_mps"].max(), pos["delta_v_mps"].max())) * 1.4
        ax.plot([lo, hi], [lo, hi], color="black", lw=1.2, ls="--", label="Δv = bound (y = x)")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)
    if len(skipped):
        text = "not shown (Δv or bound ≤ 0): " + ", ".join(
            f"{display_name(k)} {n}" for k, n in skipped.items())
        ax.text(0.99, 0.01, text, transform=ax.transAxes, ha="right", va="bottom", fontsize=8.5,
                color="0.3", bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.8"})
        ctx.note("dv_vs_bound: episodes with non-positive delta-v or bound are not drawn "
                 "(log axes): " + ", ".join(f"{display_name(k)} {n}"
                                            for k, n in skipped.items()) + ".")
    ax.set_xlabel("per-episode Δv lower bound (m/s, log)")
    ax.set_ylabel("episode Δv used (m/s, log)")
    ax.set_title("Delta-v used against the scenario's lower bound\n"
                 "(points above the line spend more than the bound)")
    return save(fig, ctx.out_dir, "dv_vs_bound", ctx.dpi)


def _read_csv(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    try:
        df = pd.read_csv(path)
    except Exception:
        return None
    return df if not df.empty else None


def training_curves(ctx: FigureContext) -> list[Path]:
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
                _placeholder(ax, f"models/{algo}/{fname} missing\n(no training log yet)")
                ctx.note(f"training_curves: models/{algo}/{fname} missing; placeholder panel.")
                continue
            x = df["timesteps"].to_numpy(float)
            y = df[ycol].to_numpy(float) * scale
            if row == 0:
                ax.plot(x, y, color=color(algo), lw=0.8, alpha=0.45, label="per rollout")
                win = max(3, len(y) // 10) if len(y) >= 6 else 1
                ax.plot(x, pd.Series(y).rolling(win, min_periods=1).mean(), color=color(algo),
                        lw=2, label=f"rolling mean ({win} rollouts)")
            else:
                ax.plot(x, y, color=color(algo), lw=1.8, marker="o", markersize=3,
                        label="validation")
                ax.set_ylim(-3, 103)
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
            from matplotlib.ticker import EngFormatter

            ax.xaxis.set_major_formatter(EngFormatter(sep=""))
            ax.legend(loc="lower right", fontsize=8.5)
    fig.suptitle("Training curves with the curriculum stages (" + ", ".join(
        f"{s.name} {s.steps:,}" for s in stages) + " steps)", fontsize=13)
    fig.tight_layout()
    return save(fig, ctx.out_dir, "training_curves", ctx.dpi)


RENDERERS = {
    "success_collision_rates": success_collision_rates,
    "cumulative_dv": cumulative_dv,
    "min_distance": min_distance,
    "reward_dv_kde": reward_dv_kde,
    "trajectories": trajectories,
    "avoidance_sample": avoidance_sample,
    "collision_sample": collision_sample,
    "dv_vs_bound": dv_vs_bound,
    "training_curves": training_curves,
}

CAPTIONS = {
    "success_collision_rates": "Success (no collision) and collision rates per controller, "
                               "with Wilson 95% confidence intervals.",
    "cumulative_dv": "Mean cumulative delta-v over time with its interquartile band (episodes "
                     "that ended early hold their final value), and the distribution of the "
                     "total delta-v per episode.",
    "min_distance": "Running minimum distance to any debris over time (mean and interquartile "
                    "band, log scale) with the collision distance r_eff and the safety buffer "
                    "d_safe shaded; with and without DQN as in the paper.",
    "reward_dv_kde": "Joint kernel density of episode reward and delta-v per controller "
                     "(controllers with a degenerate distribution drawn as points).",
    "trajectories": "Sample agent trajectories: inertial (ECI) and as the offset from the "
                    "nominal slot in the RTN frame.",
    "avoidance_sample": "Avoidance sample: agent, nearest debris, thrust vectors and the "
                        "closest approach in a local frame; separation and thrust over time.",
    "collision_sample": "Collision sample: agent, nearest debris and the collision point in a "
                        "local frame; separation and thrust over time.",
    "dv_vs_bound": "Per-episode delta-v against the scenario's delta-v lower bound (log-log), "
                   "with the y = x line.",
    "training_curves": "Training reward and validation success rate against environment "
                       "steps, curriculum stage boundaries as vertical lines.",
}


def render_all(ctx: FigureContext, names: Sequence[str] = FIGURES) -> dict[str, list[Path]]:
    """Render every figure; a figure that fails becomes a placeholder and a note."""
    out: dict[str, list[Path]] = {}
    with plt.rc_context():
        sns.set_theme(context="notebook", style="whitegrid")
        plt.rcParams["svg.hashsalt"] = "satavoid-report"
        plt.rcParams["svg.fonttype"] = "path"
        for name in names:
            try:
                out[name] = RENDERERS[name](ctx)
            except Exception as err:  # the report must still be written
                plt.close("all")
                ctx.note(f"{name}: rendering failed ({type(err).__name__}: {err}); "
                         "placeholder figure.")
                out[name] = _placeholder_figure(ctx, name, name.replace("_", " "),
                                                f"rendering failed:\n{type(err).__name__}")
    return out
