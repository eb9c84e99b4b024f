"""What every figure family shares: the telemetry reader, per-step statistics, the figure
context (inputs, notes), colours, placeholders and the atomic PNG + SVG writer."""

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
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter  # noqa: E402

from satavoid.config import Params  # noqa: E402
from satavoid.reporting.tables import display_name, order_controllers  # noqa: E402

_CB = sns.color_palette("colorblind", 10)
COLORS: dict[str, Any] = {"ppo": _CB[0], "dqn": _CB[1], "rule_based": _CB[2],
                          "impulsive": "#8c564b", "no_action": _CB[7], "optimal": _CB[4],
                          "rule_final_cdm": _CB[9]}
SUCCESS_COLOR = _CB[2]
COLLISION_COLOR = _CB[3]
OUTCOME_COLORS: dict[str, Any] = {"success": _CB[2], "timeout": _CB[8],
                                  "fuel_depleted": _CB[9], "collision": _CB[3]}
AGENT_COLOR = "#1a9641"  # the paper's green agent
DEBRIS_COLOR = "#e6b800"  # the paper's yellow debris
THRUST_COLOR = "#f07c00"  # the paper's orange thrust vector
HIT_COLOR = "#d7191c"  # the paper's red collision marker
BOUND_COLOR = "0.15"  # the per-episode delta-v lower bound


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

    def columns(self, key: str) -> list[str]:
        """The columns of one controller's partition (its Parquet schema)."""
        import pyarrow.dataset as ds

        return list(ds.dataset(self.root / f"controller={key}", format="parquet").schema.names)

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
    final: np.ndarray | None = None  # each episode's last value

    def padded(self, n: int) -> StepStats:
        if len(self.step) >= n:
            return self
        extra = n - len(self.step)

        def pad(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a, np.full(extra, a[-1])])

        return StepStats(np.arange(1, n + 1), pad(self.mean), pad(self.q25), pad(self.median),
                         pad(self.q75), self.episodes, self.final)


def _held_matrix(episode: np.ndarray, step: np.ndarray, value: np.ndarray) -> np.ndarray:
    """episodes x steps matrix, each row forward-filled past the episode's last step."""
    uniq, inv = np.unique(episode, return_inverse=True)
    n_steps = int(step.max())
    m = np.full((len(uniq), n_steps), np.nan)
    m[inv, step.astype(np.int64) - 1] = value
    idx = np.where(~np.isnan(m), np.arange(n_steps)[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    return m[np.arange(len(uniq))[:, None], idx]


def matrix_stats(m: np.ndarray) -> StepStats:
    with np.errstate(all="ignore"):
        q = np.nanquantile(m, [0.25, 0.5, 0.75], axis=0)
        mean = np.nanmean(m, axis=0)
    return StepStats(np.arange(1, m.shape[1] + 1), mean, q[0], q[1], q[2], m.shape[0],
                     m[:, -1].copy())


def step_stats(tel: Telemetry, key: str, columns: Sequence[str]) -> dict[str, StepStats]:
    df = tel.read(key, ["episode", "step", *columns])
    out: dict[str, StepStats] = {}
    if df.empty:
        return out
    ep = df["episode"].to_numpy()
    st = df["step"].to_numpy()
    for col in columns:
        out[col] = matrix_stats(_held_matrix(ep, st, df[col].to_numpy(dtype=float)))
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
        if self.episodes.empty or "controller" not in self.episodes:
            return []
        return order_controllers(self.episodes["controller"].astype(str).unique())

    def missing_episode_columns(self, figure: str, columns: Sequence[str]) -> list[str]:
        """The `columns` episodes.parquet lacks, noted once under the figure's name."""
        missing = [c for c in columns if c not in self.episodes.columns]
        if missing and not self.episodes.empty:
            self.note(f"{figure}: episodes.parquet has no column {', '.join(missing)}; "
                      "placeholder where it is needed.")
        return missing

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
            # a fixed salt for the SVG element ids and text as paths: the same figure gives
            # the same bytes, in every report that saves through here
            with plt.rc_context({"svg.hashsalt": "satavoid-report", "svg.fonttype": "path"}):
                fig.savefig(tmp, format=ext, dpi=dpi, bbox_inches=bbox, metadata=meta)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        paths.append(path)
    plt.close(fig)
    return paths


# --------------------------------------------------------------------------- helpers
def placeholder(ax: plt.Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=11,
            color="0.35", wrap=True,
            bbox={"boxstyle": "round", "facecolor": "0.96", "edgecolor": "0.7"})
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)


def placeholder_figure(title: str, text: str) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.set_title(title)
    placeholder(ax, text)
    ax.set_xlabel("(no data)")
    ax.set_ylabel("(no data)")
    ax.legend(handles=[Patch(facecolor="0.96", edgecolor="0.7", label="placeholder: no data")],
              loc="lower right")
    return fig


def write_plot_csv(ctx: FigureContext, rel: str, df: pd.DataFrame) -> None:
    if ctx.plots_dir is None:
        return
    from satavoid.reporting.tables import atomic_write_csv

    atomic_write_csv(df, ctx.plots_dir / rel)


def fmt_m(x: float) -> str:
    return f"{x / 1000:,.1f} km" if x >= 10_000 else f"{x:,.0f} m"


def fmt_num(x: float) -> str:
    """A tick label without trailing zeros: 0, 0.01, 0.5, 10, 1,000."""
    if x == 0:
        return "0"
    if abs(x) >= 1:
        return f"{x:,.0f}" if float(x).is_integer() else f"{x:,.1f}"
    return f"{x:.6f}".rstrip("0").rstrip(".")


def symlog_axis(ax: plt.Axes, which: str, positive: np.ndarray, *, scale: float = 1.0,
                linscale: float = 0.35) -> float:
    """A symmetric-log axis for data spanning decades down to zero: linear below the
    decade under the smallest positive value, plain-number tick labels in the data unit
    divided by `scale`. Returns the linear threshold (in plotted units)."""
    pos = np.asarray(positive, float)
    pos = pos[np.isfinite(pos) & (pos > 0)]
    lin = 10.0 ** np.floor(np.log10(float(pos.min()))) if len(pos) else 1.0
    setter = ax.set_yscale if which == "y" else ax.set_xscale
    setter("symlog", linthresh=lin, linscale=linscale)
    axis = ax.yaxis if which == "y" else ax.xaxis
    axis.set_major_formatter(FuncFormatter(lambda v, _: fmt_num(v / scale)))
    return lin


def plain_log_ticks(axis: Any, lo: float, hi: float, max_ticks: int = 10) -> None:
    """Ticks at k times a power of ten between lo and hi on a log axis (the finest of
    1..9 with halves, 1..9, 1-2-5, 1-3, decades that keeps at most `max_ticks`), labelled as
    plain numbers (0.2, 5, 100) instead of 2x10^-1."""
    e0, e1 = int(np.floor(np.log10(lo))), int(np.ceil(np.log10(hi)))
    ticks: list[float] = []
    for subs in ((1, 1.5, 2, 2.5, 3, 3.5, 4, 5, 6, 7, 8, 9), (1, 2, 3, 4, 5, 6, 8), (1, 2, 5),
                 (1, 3), (1,)):
        ticks = [k * 10.0**e for e in range(e0, e1 + 1) for k in subs
                 if lo * 0.999 <= k * 10.0**e <= hi * 1.001]
        if len(ticks) <= max_ticks:
            break
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FuncFormatter(lambda v, _: fmt_num(v)))
    axis.set_minor_formatter(NullFormatter())


def danger_zone(ax: plt.Axes, r_eff: float, d_safe: float, floor: float) -> list[Any]:
    ax.axhspan(floor, r_eff, color=HIT_COLOR, alpha=0.13, lw=0)
    ax.axhspan(r_eff, d_safe, color=THRUST_COLOR, alpha=0.10, lw=0)
    ax.axhline(r_eff, color=HIT_COLOR, lw=1, ls="--")
    ax.axhline(d_safe, color=THRUST_COLOR, lw=1, ls="--")
    return [Patch(facecolor=HIT_COLOR, alpha=0.3, label=f"collision: d < r_eff = {r_eff:,.0f} m"),
            Patch(facecolor=THRUST_COLOR, alpha=0.25,
                  label=f"danger zone: d < d_safe = {d_safe:,.0f} m")]


def bound_per_episode(ctx: FigureContext) -> np.ndarray:
    """The per-episode delta-v lower bound (m/s), one value per scenario; empty if absent."""
    eps = ctx.episodes
    if eps.empty or "dv_bound_mps" not in eps or "episode" not in eps:
        return np.array([])
    b = eps.drop_duplicates("episode")["dv_bound_mps"].to_numpy(float)
    return b[np.isfinite(b) & (b > 0)]
