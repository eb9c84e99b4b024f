"""The report figures on synthetic inputs: what each one draws, not only that it renders.

Figures are captured as they are saved (Figure.savefig is wrapped), so the tests read the
artists and axis limits of the figure that went into the PNG.
"""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib.figure
import numpy as np
import pandas as pd
import pytest

from satavoid.reporting import figures, report, synthetic
from satavoid.reporting.tables import display_name
from tests.conftest import make_params

CONTROLLERS = ("ppo", "dqn", "rule_based", "impulsive", "no_action", "optimal")
OUTCOMES = ("success", "timeout", "fuel_depleted", "collision")


@pytest.fixture(scope="module")
def params():
    return make_params({"report": {"dpi": 150, "sample_episodes": 2}})


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, params):
    root = tmp_path_factory.mktemp("figs")
    synthetic.write_synthetic_inputs(root, params, controllers=CONTROLLERS, episodes=16,
                                     max_steps=40, training_logs=("ppo",))
    return root


def _with_pc(episodes: pd.DataFrame) -> pd.DataFrame:
    """A stand-in Pc (a Gaussian of the miss distance): decades apart per controller."""
    df = episodes.copy()
    d = df["min_distance_m"].to_numpy(float)
    df["pc_final"] = np.exp(-0.5 * (d / 120.0) ** 2) * 0.05
    df["pc_initial"] = df.groupby("episode")["pc_final"].transform("max")
    df.loc[df.index[:2], "pc_final"] = np.nan  # not evaluated: left out, not a crash
    return df


def _ctx(params, root: Path, out: Path, *, episodes: pd.DataFrame | None = None,
         metrics: dict | None = None, telemetry: Path | None = None) -> figures.FigureContext:
    m = metrics if metrics is not None else report.load_metrics(root / "reports" / "metrics.json")
    eps = episodes if episodes is not None else report.load_episodes(
        root / "data" / "eval" / "episodes.parquet", [])
    return figures.FigureContext(params=params, out_dir=out / "figures", metrics=m,
                                 episodes=eps,
                                 telemetry=figures.Telemetry(telemetry or root / "data"
                                                             / "telemetry"),
                                 models_dir=root / "models", plots_dir=out / "plots")


def _capture(mp: pytest.MonkeyPatch) -> dict[str, matplotlib.figure.Figure]:
    """The figures as they are saved, by name (save() writes `.<name>.<ext>.tmp`)."""
    figs: dict[str, matplotlib.figure.Figure] = {}
    orig = matplotlib.figure.Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        figs[Path(fname).name.lstrip(".").split(".")[0]] = self
        return orig(self, fname, *args, **kwargs)

    mp.setattr(matplotlib.figure.Figure, "savefig", savefig)
    return figs


@pytest.fixture(scope="module")
def rendered(inputs, params, tmp_path_factory):
    """Every figure rendered once from the synthetic inputs with a stand-in Pc."""
    eps = _with_pc(report.load_episodes(inputs / "data" / "eval" / "episodes.parquet", []))
    ctx = _ctx(params, inputs, tmp_path_factory.mktemp("rendered"), episodes=eps)
    with pytest.MonkeyPatch.context() as mp:
        figs = _capture(mp)
        out = figures.render_all(ctx)
    return ctx, out, figs


def _is_label_of(label: str, name: str) -> bool:
    """A legend label naming the controller: its name alone or followed by a remark."""
    return label == name or label.startswith(name + " (")


# --------------------------------------------------------------------------- all figures
def test_every_figure_renders_with_pc(rendered):
    ctx, out, figs = rendered
    assert set(figs) == set(figures.FIGURES)
    assert "risk" in figures.FIGURES
    assert set(out) == set(figures.FIGURES)
    for name, paths in out.items():
        png = next(p for p in paths if p.suffix == ".png")
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not any("rendering failed" in n for n in ctx.notes), ctx.notes
    assert not any(n.startswith("risk:") and "placeholder" in n for n in ctx.notes), ctx.notes
    assert all(name in figures.CAPTIONS for name in figures.FIGURES)


def test_every_figure_renders_without_optional_columns(inputs, params, tmp_path):
    """Older evaluations: no pc_*, no dv_bound_mps, no offsets in the telemetry, no
    mission success or terminations in metrics.json. Placeholders and notes, no failure."""
    import pyarrow.dataset as ds
    import pyarrow.parquet as pq

    eps = report.load_episodes(inputs / "data" / "eval" / "episodes.parquet", [])
    eps = eps.drop(columns=["dv_bound_mps"])
    metrics = report.load_metrics(inputs / "reports" / "metrics.json")
    for m in metrics.values():
        for k in ("mission_success_rate", "mission_success_rate_ci95", "terminations"):
            m.pop(k, None)
    tel = tmp_path / "telemetry"
    for key in CONTROLLERS:
        table = ds.dataset(inputs / "data" / "telemetry" / f"controller={key}",
                           format="parquet").to_table()
        keep = [c for c in table.column_names if not c.startswith("offset_")]
        (tel / f"controller={key}").mkdir(parents=True)
        pq.write_table(table.select(keep), tel / f"controller={key}" / "part-0.parquet")
    ctx = _ctx(params, inputs, tmp_path, episodes=eps, metrics=metrics, telemetry=tel)
    out = figures.render_all(ctx)
    assert set(out) == set(figures.FIGURES)
    assert not any("rendering failed" in n for n in ctx.notes), ctx.notes
    text = " ".join(ctx.notes)
    assert "pc_final" in text  # the risk figure says why it is a placeholder
    assert "dv_bound_mps" in text
    assert "offset_" in text


def test_module_split_keeps_the_public_names():
    import importlib
    import inspect

    for name in ("FIGURES", "CAPTIONS", "RENDERERS", "FigureContext", "Telemetry", "save",
                 "render_all", "pick_avoidance_episode", "pick_collision_episode",
                 "_held_matrix", "step_stats", "StepStats"):
        assert hasattr(figures, name), name
    assert set(figures.RENDERERS) == set(figures.FIGURES)
    pkg = Path(figures.__file__).parent
    assert Path(figures.__file__).name == "__init__.py", "figures is a package, per family"
    mods = sorted(p for p in pkg.glob("*.py"))
    assert len(mods) >= 4
    for p in mods:
        n = len(p.read_text().splitlines())
        assert n <= 450, f"{p.name}: {n} lines"
        importlib.import_module(f"satavoid.reporting.figures.{p.stem}")
    assert inspect.getmodule(figures.render_all).__name__.startswith(
        "satavoid.reporting.figures")


# --------------------------------------------------------------------------- outcomes
def test_outcome_bars_are_the_terminations(rendered):
    ctx, _, figs = rendered
    fig = figs["success_collision_rates"]
    patches = {p.get_gid(): p for ax in fig.axes for p in ax.patches
               if (p.get_gid() or "").startswith("outcome:")}
    seen = set()
    for key, m in ctx.metrics.items():
        n = m["episodes"]
        bottom = 0.0
        for o in OUTCOMES:  # stacked bottom-up: mission success leads
            p = patches[f"outcome:{key}:{o}"]
            assert p.get_height() == pytest.approx(100.0 * m["terminations"][o] / n), (key, o)
            assert p.get_y() == pytest.approx(bottom), (key, o)
            bottom += p.get_height()
            seen.add(m["terminations"][o] > 0 and o)
        assert bottom == pytest.approx(100.0)
    assert {"success", "timeout", "fuel_depleted", "collision"} <= seen  # all four drawn
    # the paper's no-collision rate, marked per controller
    mark = next(ln for ax in fig.axes for ln in ax.lines if ln.get_gid() == "no-collision")
    keys = [k for k in figures.order_controllers(ctx.metrics)]
    np.testing.assert_allclose(mark.get_ydata(), [100 * ctx.metrics[k]["success_rate"]
                                                  for k in keys])


# --------------------------------------------------------------------------- delta-v
def test_dv_vs_bound_limits_follow_the_data(rendered):
    ctx, _, figs = rendered
    fig = figs["dv_vs_bound"]
    ax = next(a for a in fig.axes if a.get_xscale() == "log" and "bound" in a.get_xlabel())
    assert ax.get_yscale() == "log"
    eps = ctx.episodes
    pos = eps[(eps["delta_v_mps"] > 0) & (eps["dv_bound_mps"] > 0)]
    for lim, col in ((ax.get_xlim(), "dv_bound_mps"), (ax.get_ylim(), "delta_v_mps")):
        lo, hi = float(pos[col].min()), float(pos[col].max())
        assert lim[0] <= lo and lim[1] >= hi, (col, lim, lo, hi)
        assert (lim[1] / lim[0]) <= 3.0 * (hi / lo), (col, lim, lo, hi)
    # one colour per controller: every controller with positive points has its own colour
    colours = {}
    for coll in ax.collections:
        lab = coll.get_label()
        if lab and not lab.startswith("_") and len(coll.get_offsets()):
            colours[lab] = tuple(np.round(coll.get_facecolor()[0][:3], 3))
    names = {display_name(k) for k in set(pos["controller"])}
    for name in names:
        assert any(_is_label_of(lab, name) for lab in colours), (name, list(colours))
    assert len(set(colours.values())) >= len(names)
    assert any("bound" in (ln.get_label() or "") for ln in ax.lines)  # y = x


def test_cumulative_dv_every_line_readable(rendered):
    ctx, _, figs = rendered
    fig = figs["cumulative_dv"]
    ax = next(a for a in fig.axes if "cumulative" in a.get_ylabel())
    assert ax.get_yscale() in ("log", "symlog")
    y0, y1 = ax.get_ylim()
    for key in CONTROLLERS:
        final = float(ctx.episodes.loc[ctx.episodes["controller"] == key, "delta_v_mps"].mean())
        ln = next(ln for ln in ax.lines if _is_label_of(ln.get_label(), display_name(key)))
        if final <= 0:
            continue
        top = float(np.nanmax(ln.get_ydata()))
        frac = ax.transScale.transform([(1.0, top)])[0][1]
        lo = ax.transScale.transform([(1.0, y0)])[0][1]
        hi = ax.transScale.transform([(1.0, y1)])[0][1]
        assert (frac - lo) / (hi - lo) >= 0.1, (key, top, (y0, y1))  # off the floor
    assert any("bound" in ln.get_label() for ln in ax.lines)


# --------------------------------------------------------------------------- trajectories
_UNIT_M = {"10³ km": 1e6, "km": 1e3, "m": 1.0}


def _length_unit(label: str) -> float | None:
    m = re.search(r"\((10³ km|km|m)\b", label)
    return _UNIT_M[m.group(1)] if m else None


def test_trajectories_scale_is_the_offsets(rendered):
    ctx, _, figs = rendered
    fig = figs["trajectories"]
    off_max = 0.0
    for key in CONTROLLERS:
        t = ctx.telemetry.read(key, ["offset_r_m", "offset_t_m", "offset_n_m"])
        off_max = max(off_max, float(np.sqrt((t.to_numpy() ** 2).sum(axis=1)).max()))
    assert off_max > 0
    spans = []
    for ax in fig.axes:
        getters = [(ax.get_xlabel(), ax.get_xlim), (ax.get_ylabel(), ax.get_ylim)]
        if hasattr(ax, "get_zlim"):
            getters.append((ax.get_zlabel(), ax.get_zlim))
        for label, lim in getters:
            unit = _length_unit(label)
            if unit is None:
                continue
            top = max(abs(v) for v in lim()) * unit
            spans.append(top)
            assert top <= 3.0 * off_max, (label, lim(), off_max)  # not the ECI radius
    assert spans, "no axis in metres or kilometres"
    assert max(spans) >= off_max * 0.5  # the offsets set the scale


# --------------------------------------------------------------------------- risk
def test_risk_figure_thresholds_and_points(rendered):
    ctx, _, figs = rendered
    eps = ctx.episodes
    fig = figs["risk"]
    ax = next(a for a in fig.axes if a.get_xscale() == "log" and "Δv" in a.get_ylabel())
    verticals = {round(float(ln.get_xdata()[0]), 12) for ln in ax.lines
                 if len(set(np.asarray(ln.get_xdata(), float))) == 1}
    assert {1e-4, 1e-5} <= verticals
    n_points = sum(len(c.get_offsets()) for c in ax.collections)
    assert n_points == int(eps["pc_final"].notna().sum())
    lo, hi = ax.get_xlim()
    finite = eps["pc_final"].dropna()
    assert lo <= max(float(finite[finite > 0].min()), 1e-10) and hi >= float(finite.max())


def test_risk_placeholder_without_pc(inputs, params, tmp_path):
    ctx = _ctx(params, inputs, tmp_path)
    assert "pc_final" not in ctx.episodes
    out = figures.render_all(ctx, ["risk"])
    assert {p.suffix for p in out["risk"]} == {".png", ".svg"}
    assert not any("rendering failed" in n for n in ctx.notes), ctx.notes
    assert any(n.startswith("risk:") and "pc_final" in n for n in ctx.notes), ctx.notes
