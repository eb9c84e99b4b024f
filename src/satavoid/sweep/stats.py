"""Seed statistics of a sweep, from its trial records alone (rliable's estimators).

Per setting, trained controller and metric (from each trial's metrics.json): the number of
seeds, the mean and the interquartile mean (IQM, rliable.metrics.aggregate_iqm: the mean of
the middle 50 % of the seeds, scipy's trim_mean with 25 % cut each side) each with a 95 %
stratified-bootstrap percentile interval, the worst seed, and the probability of
improvement (rliable.metrics.probability_of_improvement: P(X > Y) + P(X = Y) / 2 over every
pair of seeds) over the reference, with its bootstrap interval. The reference is a setting
(the same controller in that setting) or a classical controller (its value in each trial of
the same setting; a deterministic controller gives the same value for every seed). Lower is
better for avg_delta_v_mps: its probability of improvement is P(X < Y) and its worst seed the
highest.

The bootstrap is stratified by task as rliable's (one task here, so it resamples the seeds
with replacement), with a fixed seed: the same records give the same tables. Each row draws
its resamples from a generator of its own, made from that seed and the row's sample sizes
(resample_rng): a row's interval depends on its own scores only, not on which other
settings, controllers or metrics the sweep has or in what order, and rows of equal size
resample the same seed positions (the rows of a setting are paired, seed by seed). It is done with
numpy here because rliable.library imports arch, and arch < 8 (what rliable 1.2.0 accepts)
does not import under pandas 3; rliable.metrics, which has the estimators, does.
Outputs (report_dir): summary.{md,csv,tex,json}, figures/sweep_iqm.{png,svg}.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

LOWER_IS_BETTER = ("avg_delta_v_mps",)
COLUMNS = (
    "setting",
    "controller",
    "metric",
    "n",
    "mean",
    "mean_lo",
    "mean_hi",
    "iqm",
    "iqm_lo",
    "iqm_hi",
    "worst",
    "worst_seed",
    "reference",
    "poi",
    "poi_lo",
    "poi_hi",
)
BOOTSTRAP_SEED = 20260101


def iqm(x: np.ndarray) -> float:
    from rliable import metrics

    return float(metrics.aggregate_iqm(np.asarray(x, dtype=float).reshape(-1, 1)))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 (rliable), X and Y one score per seed."""
    from rliable import metrics

    return float(
        metrics.probability_of_improvement(
            np.asarray(x, float).reshape(-1, 1), np.asarray(y, float).reshape(-1, 1)
        )
    )


def _trim_mean_rows(s: np.ndarray) -> np.ndarray:
    from scipy.stats import trim_mean

    return trim_mean(s, 0.25, axis=1)


def resample_rng(seed: int, *sizes: int) -> np.random.Generator:
    """The bootstrap generator of one row: from the seed and the row's sample sizes alone."""
    return np.random.default_rng([int(seed), *(int(n) for n in sizes)])


def bootstrap_ci(
    x: np.ndarray, stat: str, reps: int, rng: np.random.Generator, level: float = 0.95
) -> tuple[float, float]:
    """Percentile interval of `stat` ("mean" | "iqm") over `reps` resamples of the seeds."""
    x = np.asarray(x, float)
    s = x[rng.integers(0, len(x), size=(reps, len(x)))]
    v = s.mean(axis=1) if stat == "mean" else _trim_mean_rows(s)
    a = (1 - level) / 2
    return float(np.quantile(v, a)), float(np.quantile(v, 1 - a))


def seed_stats(x: np.ndarray, seeds, lower: bool, reps: int, seed: int) -> dict[str, float | int]:
    """One row's per-seed scores x (seeds[i] scored x[i]): the mean and the IQM, each with its
    95 % percentile bootstrap interval from the row's own generators (resample_rng: the seed
    and the number of seeds), and the worst seed (the highest x if lower is better)."""
    x = np.asarray(x, float)
    n = len(x)
    mean_lo, mean_hi = bootstrap_ci(x, "mean", reps, resample_rng(seed, n))
    iqm_lo, iqm_hi = bootstrap_ci(x, "iqm", reps, resample_rng(seed, n))
    w = int(np.argmax(x) if lower else np.argmin(x))
    return {
        "mean": float(x.mean()),
        "mean_lo": mean_lo,
        "mean_hi": mean_hi,
        "iqm": iqm(x),
        "iqm_lo": iqm_lo,
        "iqm_hi": iqm_hi,
        "worst": float(x[w]),
        "worst_seed": int(seeds[w]),
    }


def poi_ci(
    x: np.ndarray, y: np.ndarray, reps: int, rng: np.random.Generator, level: float = 0.95
) -> tuple[float, float]:
    x, y = np.asarray(x, float), np.asarray(y, float)
    xs = x[rng.integers(0, len(x), size=(reps, len(x)))]
    ys = y[rng.integers(0, len(y), size=(reps, len(y)))]
    gt = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
    eq = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
    v = gt + 0.5 * eq
    a = (1 - level) / 2
    return float(np.quantile(v, a)), float(np.quantile(v, 1 - a))


def _value(metrics: dict, controller: str, metric: str) -> float:
    v = (metrics.get(controller) or {}).get(metric)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def summarize(
    records: list[dict],
    algorithms: tuple[str, ...],
    metrics: tuple[str, ...],
    reference: str,
    reps: int = 2000,
) -> list[dict[str, Any]]:
    """The table rows (COLUMNS) for the "done" records."""
    from satavoid.sweep.spec import CLASSICAL

    done = [r for r in records if r.get("status") == "done"]
    settings = list(dict.fromkeys(r["setting"] for r in done))
    rows = []

    def scores(setting: str, ctrl: str, metric: str) -> tuple[np.ndarray, np.ndarray]:
        rs = sorted((r for r in done if r["setting"] == setting), key=lambda r: r["seed"])
        vals = np.array([_value(r["metrics"], ctrl, metric) for r in rs])
        seeds = np.array([r["seed"] for r in rs])
        ok = ~np.isnan(vals)
        return vals[ok], seeds[ok]

    for setting in settings:
        ctrls = [*algorithms] + ([reference] if reference in CLASSICAL else [])
        for ctrl in ctrls:
            for metric in metrics:
                x, seeds = scores(setting, ctrl, metric)
                lower = metric in LOWER_IS_BETTER
                row: dict[str, Any] = {
                    "setting": setting,
                    "controller": ctrl,
                    "metric": metric,
                    "n": int(len(x)),
                }
                if len(x) == 0:
                    rows.append({**{c: None for c in COLUMNS}, **row})
                    continue
                row.update(seed_stats(x, seeds, lower, reps, BOOTSTRAP_SEED))
                row["reference"] = None
                row["poi"] = row["poi_lo"] = row["poi_hi"] = None
                if ctrl in algorithms:
                    if reference in CLASSICAL:
                        y, _ = scores(setting, reference, metric)
                        ref_name = reference
                    elif setting != reference:
                        y, _ = scores(reference, ctrl, metric)
                        ref_name = f"{reference}/{ctrl}"
                    else:
                        y, ref_name = np.array([]), None
                    if len(y):
                        sx, sy = (-x, -y) if lower else (x, y)
                        row["reference"] = ref_name
                        row["poi"] = probability_of_improvement(sx, sy)
                        row["poi_lo"], row["poi_hi"] = poi_ci(
                            sx, sy, reps, resample_rng(BOOTSTRAP_SEED, len(x), len(y))
                        )
                rows.append(row)
    return rows


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _markdown(rows: list[dict], failed: list[dict], title: str) -> str:
    head = [
        "setting",
        "controller",
        "metric",
        "n",
        "mean [95% CI]",
        "IQM [95% CI]",
        "worst (seed)",
        "P(improvement) vs reference",
    ]
    lines = [
        f"# {title}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join("---" for _ in head) + "|",
    ]
    for r in rows:
        if not r["n"]:
            cells = [r["setting"], r["controller"], r["metric"], "0", "", "", "", ""]
        else:
            poi = (
                ""
                if r["poi"] is None
                else (f"{r['poi']:.3f} [{r['poi_lo']:.3f}, {r['poi_hi']:.3f}] vs {r['reference']}")
            )
            cells = [
                r["setting"],
                r["controller"],
                r["metric"],
                str(r["n"]),
                f"{r['mean']:.4g} [{r['mean_lo']:.4g}, {r['mean_hi']:.4g}]",
                f"{r['iqm']:.4g} [{r['iqm_lo']:.4g}, {r['iqm_hi']:.4g}]",
                f"{r['worst']:.4g} ({r['worst_seed']})",
                poi,
            ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Intervals: 95 % stratified bootstrap (percentile) over seeds. IQM: mean of "
        "the middle 50 % of seeds. Lower is better for avg_delta_v_mps.",
    ]
    if failed:
        lines += ["", "## Failed trials", ""]
        lines += [
            f"- {f['trial_id']} ({f['setting']}, seed {f['seed']}): {str(f.get('error', ''))[:300]}"
            for f in failed
        ]
    return "\n".join(lines) + "\n"


def _tex(rows: list[dict]) -> str:
    def esc(s: str) -> str:
        return s.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")

    out = [
        r"\begin{tabular}{lllrllll}",
        r"\toprule",
        r"setting & controller & metric & $n$ & mean [95\% CI] & IQM [95\% CI] & "
        r"worst (seed) & P(impr.) \\",
        r"\midrule",
    ]
    for r in rows:
        if not r["n"]:
            continue
        poi = "" if r["poi"] is None else f"{r['poi']:.3f} [{r['poi_lo']:.3f}, {r['poi_hi']:.3f}]"
        out.append(
            " & ".join(
                [
                    esc(r["setting"]),
                    esc(r["controller"]),
                    esc(r["metric"]),
                    str(r["n"]),
                    f"{r['mean']:.4g} [{r['mean_lo']:.4g}, {r['mean_hi']:.4g}]",
                    f"{r['iqm']:.4g} [{r['iqm_lo']:.4g}, {r['iqm_hi']:.4g}]",
                    f"{r['worst']:.4g} ({r['worst_seed']})",
                    poi,
                ]
            )
            + r" \\"
        )
    out += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(out) + "\n"


def figure(
    rows: list[dict],
    records: list[dict],
    metrics: tuple[str, ...],
    out_dir: Path,
    title: str,
    dpi: int = 150,
) -> list[Path]:
    """One panel per metric: each seed's value (dots), the IQM (bar) and its 95 % interval,
    per setting and controller."""
    from satavoid.reporting.figures.common import plt, save

    keys = list(dict.fromkeys((r["setting"], r["controller"]) for r in rows if r["n"]))
    fig, axes = plt.subplots(
        1,
        len(metrics),
        figsize=(3.6 * len(metrics), 0.55 * len(keys) + 1.6),
        squeeze=False,
        sharey=True,
    )
    done = [r for r in records if r.get("status") == "done"]
    palette = plt.get_cmap("tab10")
    ctrl_color = {c: palette(i % 10) for i, c in enumerate(dict.fromkeys(c for _, c in keys))}
    for ax, metric in zip(axes[0], metrics, strict=True):
        for i, (s, c) in enumerate(keys):
            r = next(
                (r for r in rows if (r["setting"], r["controller"], r["metric"]) == (s, c, metric)),
                None,
            )
            if r is None or not r["n"]:
                continue
            col = ctrl_color[c]
            ax.errorbar(
                r["iqm"],
                i,
                xerr=[[r["iqm"] - r["iqm_lo"]], [r["iqm_hi"] - r["iqm"]]],
                fmt="s",
                color=col,
                capsize=4,
                markersize=7,
                zorder=3,
            )
            vals = [_value(t["metrics"], c, metric) for t in done if t["setting"] == s]
            vals = [v for v in vals if not math.isnan(v)]
            ax.scatter(
                vals,
                np.full(len(vals), i) + 0.18,
                s=14,
                color=col,
                alpha=0.6,
                zorder=2,
                edgecolors="none",
            )
        ax.set_title(metric + (" (lower better)" if metric in LOWER_IS_BETTER else ""), fontsize=9)
        if metric.endswith("_rate"):
            ax.set_xlim(-0.04, 1.04)
        ax.grid(axis="x", alpha=0.3)
        ax.set_ylim(-0.6, len(keys) - 0.4)
    axes[0][0].set_yticks(range(len(keys)))
    axes[0][0].set_yticklabels([f"{s} / {c}" for s, c in keys], fontsize=8)
    axes[0][0].invert_yaxis()
    fig.suptitle(f"{title}: IQM and 95 % bootstrap interval (squares), seeds (dots)", fontsize=10)
    # room for the title above the panels' own titles (a short figure: in inches)
    fig.subplots_adjust(top=1.0 - 0.75 / fig.get_figheight(), wspace=0.12)
    return save(fig, out_dir, "sweep_iqm", dpi)


def kept_records(
    records: list[dict], algorithms: tuple[str, ...], reference: str, metrics: tuple[str, ...]
) -> list[dict]:
    """The finished records cut to what summarize reads: trial id, setting, seed, and the
    summarised controllers' metrics."""
    ctrls = [*algorithms, reference]
    out = []
    for r in records:
        if r.get("status") != "done":
            continue
        m = r.get("metrics") or {}
        out.append(
            {
                "trial_id": r["trial_id"],
                "setting": r["setting"],
                "seed": r["seed"],
                "status": "done",
                "metrics": {c: {k: m[c][k] for k in metrics if k in m[c]} for c in ctrls if c in m},
            }
        )
    return out


def summary_records(spec) -> dict[str, dict]:
    """The records kept in the sweep's summary.json (kept_records), by trial id, for the
    spec's trials; {} if there is none or it is another sweep's."""
    import json

    f = Path(spec.report_dir) / "summary.json"
    if not f.is_file():
        return {}
    d = json.loads(f.read_text())
    if d.get("sweep") != spec.name:
        return {}
    ids = {t.trial_id for t in spec.trials}
    return {r["trial_id"]: r for r in d.get("records") or [] if r.get("trial_id") in ids}


def write_summary(spec, records: dict[str, dict]) -> dict[str, Any]:
    """Tables and figure under spec.report_dir from the records; returns what it wrote."""
    from satavoid.fileio import atomic_write_json, atomic_write_text, write_csv

    recs = [records[t.trial_id] for t in spec.trials if t.trial_id in records]
    rows = summarize(recs, spec.algorithms, spec.metrics, spec.reference, spec.bootstrap_reps)
    failed = [r for r in recs if r.get("status") != "done"]
    missing = [t.trial_id for t in spec.trials if t.trial_id not in records]
    out = Path(spec.report_dir)
    title = f"Sweep {spec.name}"
    files = [
        atomic_write_text(out / "summary.md", _markdown(rows, failed, title)),
        write_csv(out / "summary.csv", COLUMNS, [{c: r.get(c) for c in COLUMNS} for r in rows]),
        atomic_write_text(out / "summary.tex", _tex(rows)),
        atomic_write_json(
            out / "summary.json",
            {
                "sweep": spec.name,
                "reference": spec.reference,
                "trials": len(spec.trials),
                "done": len(recs) - len(failed),
                "failed": [f["trial_id"] for f in failed],
                "missing": missing,
                "rows": rows,
                # each finished trial's scores: the summary can be recomputed from this file
                # alone once the trial folders are gone (satavoid sweep --summary-only)
                "records": kept_records(recs, spec.algorithms, spec.reference, spec.metrics),
            },
        ),
    ]
    if any(r["n"] for r in rows):
        files += figure(rows, recs, spec.metrics, out / "figures", title)
    return {"rows": rows, "files": [str(f) for f in files], "failed": failed, "missing": missing}
