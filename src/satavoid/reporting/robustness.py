"""Tables and figure of the robustness suite (`satavoid.evaluation.robustness`).

From the suite's metrics.json content (`result`): table.md / table.tex (rows: variants,
columns: controllers; panels for no collision and mission success, each as a percentage
with its 95 % Wilson interval, and the mean delta-v; the acceptance check, PPO against the
optimal baseline, beside the no-collision panel), table.csv (the raw numbers, rates as
fractions, one row per variant) and figures/robustness.{png,svg}: a dot plot per metric,
variants down, one marker per controller with its interval, and the acceptance gap.
"""

from __future__ import annotations

import json
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from satavoid.fileio import atomic_write_text
from satavoid.reporting.tables import atomic_write_csv, display_name, fmt_tex, tex_escape

MARKERS = {
    "ppo": "o",
    "dqn": "s",
    "rule_based": "^",
    "impulsive": "v",
    "no_action": "X",
    "optimal": "D",
}
CSV_METRICS = (
    "success_rate",
    "success_rate_ci95_lo",
    "success_rate_ci95_hi",
    "mission_success_rate",
    "mission_success_rate_ci95_lo",
    "mission_success_rate_ci95_hi",
    "collisions",
    "avg_delta_v_mps",
    "dv_efficiency",
)
PASS = {True: "yes", False: "no", None: "—"}


def _controllers(result: Mapping[str, Any]) -> list[str]:
    return list(result["info"]["controllers"])


def _variants(result: Mapping[str, Any]) -> list[str]:
    return list(result["variants"])


def _metric(result, variant: str, ctrl: str) -> Mapping[str, Any] | None:
    return result["variants"][variant]["controllers"].get(ctrl)


def overrides_text(overrides: Mapping[str, Any]) -> str:
    """'collision.ttc_steps = [6, 9]; n_debris = [80, 100]' (no override: 'no override')."""
    if not overrides:
        return "no override"
    return "; ".join(
        f"{k.removeprefix('scenario.')} = {json.dumps(v)}" for k, v in overrides.items()
    )


# --------------------------------------------------------------------------- cells
def _rate_ci(m: Mapping[str, Any] | None, key: str, tex: bool = False) -> str:
    """'99.5 [97.2, 99.9]' (percent, 1 decimal)."""
    none = "--" if tex else "—"
    if m is None or m.get(key) is None:
        return none
    lo, hi = m.get(f"{key}_ci95") or [None, None]
    v = 100.0 * float(m[key])
    if lo is None or hi is None:
        return f"{v:.1f}"
    return f"{v:.1f} [{100.0 * float(lo):.1f}, {100.0 * float(hi):.1f}]"


def _dv(m: Mapping[str, Any] | None, tex: bool = False) -> str:
    if m is None or m.get("avg_delta_v_mps") is None:
        return "--" if tex else "—"
    x = float(m["avg_delta_v_mps"])
    if tex:
        return fmt_tex(x, "sci") if 0 < abs(x) < 1e-2 else f"{x:,.3f}".replace(",", "{,}")
    return f"{x:.2e}" if 0 < abs(x) < 1e-2 else f"{x:,.3f}"


def _gap(acc: Mapping[str, Any], tex: bool = False) -> str:
    """PPO - optimal, signed, in percentage points."""
    if acc.get("gap_pp") is None:
        return "--" if tex else "—"
    diff = 0.0 - float(acc["gap_pp"])  # (0.0 - 0.0 is +0.0: no "-0.00")
    return f"{diff:+.2f}".replace("-", "−" if not tex else "-")


PANELS = (
    ("success_rate", "No collision (success_rate), % [95% Wilson interval]"),
    ("mission_success_rate", "Mission success (mission_success_rate), % [95% Wilson interval]"),
    ("avg_delta_v_mps", "Mean Δv per episode (m/s)"),
)


def _cell(result, variant: str, ctrl: str, panel: str, tex: bool = False) -> str:
    m = _metric(result, variant, ctrl)
    return _dv(m, tex) if panel == "avg_delta_v_mps" else _rate_ci(m, panel, tex)


def _title(result) -> str:
    info = result["info"]
    return (
        f"Robustness of the {info['profile']} profile: {info['episodes_per_variant']:,} "
        f"episodes per variant (seed {info['seed']} + variant index)"
    )


def _notes(result) -> list[str]:
    info = result["info"]
    tol = info["acceptance"]["tolerance_pp"]
    notes = [
        "Variants (scenario overrides of the trained distribution): "
        + "; ".join(
            f"{v}: {d['description']} ({overrides_text(d['overrides'])})"
            for v, d in result["variants"].items()
        )
        + "."
    ]
    notes.append(
        f"Acceptance target (reported, not enforced): PPO's no-collision rate at "
        f"most {tol:g} percentage points below the optimal baseline's on each "
        f"variant; all variants: {PASS[info['acceptance']['passed_all']]}."
    )
    notes.append(
        "No collision: the paper's success rate (fuel-depleted and timed-out "
        "episodes count); mission success: no collision, inside the "
        "station-keeping tolerance at the end, fuel left. 95% intervals: Wilson "
        "score."
    )
    if info.get("skipped_controllers"):
        notes.append(
            "Not evaluated (no model): "
            + ", ".join(display_name(c) for c in info["skipped_controllers"])
            + "."
        )
    return notes


# --------------------------------------------------------------------------- markdown
def _md_panel(result, panel: str, header: str, with_acceptance: bool) -> list[str]:
    ctrls = _controllers(result)
    tol = result["info"]["acceptance"]["tolerance_pp"]
    heads = ["Variant"] + [display_name(c) for c in ctrls]
    if with_acceptance:
        heads += ["PPO − optimal (pp)", f"PPO within {tol:g} pp"]
    lines = [
        f"_{header}_",
        "",
        "| " + " | ".join(heads) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(heads) - 1)) + "|",
    ]
    for v in _variants(result):
        cells = [v] + [_cell(result, v, c, panel) for c in ctrls]
        if with_acceptance:
            acc = result["variants"][v]["acceptance"]
            cells += [_gap(acc), PASS[acc["passed"]]]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def to_markdown(result: Mapping[str, Any]) -> str:
    lines = [f"**{_title(result)}**", ""]
    for i, (panel, header) in enumerate(PANELS):
        lines += _md_panel(result, panel, header, with_acceptance=(i == 0)) + [""]
    for n in _notes(result):
        lines += [f"_{n}_", ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def summary_markdown(result: Mapping[str, Any]) -> str:
    """The no-collision panel with the acceptance check (printed by the stage)."""
    return (
        "\n".join(
            [f"**{_title(result)}**", ""] + _md_panel(result, *PANELS[0], with_acceptance=True)
        )
        + "\n"
    )


# --------------------------------------------------------------------------- LaTeX
def to_latex(result: Mapping[str, Any]) -> str:
    ctrls = _controllers(result)
    tol = result["info"]["acceptance"]["tolerance_pp"]
    ncol = 1 + len(ctrls) + 2
    heads = ["\\textbf{Variant}"] + [f"\\textbf{{{tex_escape(display_name(c))}}}" for c in ctrls]
    heads += ["\\textbf{PPO $-$ optimal (pp)}", f"\\textbf{{PPO within {tol:g} pp}}"]
    lines = [
        "% generated by satavoid.reporting.robustness; needs \\usepackage{booktabs}",
        "\\begin{table*}[t]",
        "\\centering",
        "\\footnotesize",
        f"\\caption{{{tex_escape(_title(result))}}}",
        "\\label{tab:robustness}",
        f"\\begin{{tabular}}{{@{{}}l{'r' * (ncol - 1)}@{{}}}}",
        "\\toprule",
        " & ".join(heads) + " \\\\",
    ]
    for i, (panel, header) in enumerate(PANELS):
        lines += [
            "\\midrule",
            f"\\multicolumn{{{ncol}}}{{@{{}}l}}{{\\emph{{{tex_escape(header)}}}}} \\\\",
        ]
        for v in _variants(result):
            cells = [tex_escape(v)] + [_cell(result, v, c, panel, tex=True) for c in ctrls]
            if i == 0:
                acc = result["variants"][v]["acceptance"]
                cells += [_gap(acc, tex=True), PASS[acc["passed"]].replace("—", "--")]
            else:
                cells += ["", ""]
            lines.append(" & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    for n in _notes(result):
        lines.append(f"\\par\\smallskip\\footnotesize {tex_escape(n)}")
    lines += ["\\end{table*}", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- CSV
def table_frame(result: Mapping[str, Any]) -> pd.DataFrame:
    """One row per variant: the raw numbers (rates as fractions) per controller, and the
    acceptance check."""
    ctrls = _controllers(result)
    rows = []
    for v, d in result["variants"].items():
        row: dict[str, Any] = {
            "variant": v,
            "description": d["description"],
            "seed": d["seed"],
            "episodes": d["episodes"],
            "overrides": json.dumps(d["overrides"], sort_keys=True),
        }
        for c in ctrls:
            m = d["controllers"].get(c) or {}
            for key in CSV_METRICS:
                if key.endswith("_ci95_lo") or key.endswith("_ci95_hi"):
                    base, side = key.rsplit("_", 1)
                    ci = m.get(base) or [None, None]
                    val = ci[0] if side == "lo" else ci[1]
                else:
                    val = m.get(key)
                row[f"{c}_{key}"] = val
        acc = d["acceptance"]
        row["ppo_minus_optimal_success_pp"] = (
            None if acc["gap_pp"] is None else 0.0 - float(acc["gap_pp"])
        )
        row["acceptance_tolerance_pp"] = acc["tolerance_pp"]
        row["acceptance_passed"] = acc["passed"]
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- figure
def _label(v: str, d: Mapping[str, Any]) -> str:
    text = overrides_text(d["overrides"])
    return v + "\n" + "\n".join(textwrap.wrap(text, 34))


def figure(result: Mapping[str, Any]):
    """Dot plot: no collision, mission success (95 % Wilson intervals), mean delta-v, and
    PPO minus optimal no-collision with the acceptance tolerance, one row per variant."""
    from satavoid.reporting.figures import common

    plt = common.plt
    ctrls = _controllers(result)
    variants = _variants(result)
    nv, nc = len(variants), len(ctrls)
    tol = result["info"]["acceptance"]["tolerance_pp"]
    fig, axes = plt.subplots(
        1,
        4,
        figsize=(19, 1.0 * nv + 2.2),
        sharey=True,
        gridspec_kw={"width_ratios": [1.25, 1.25, 1.05, 0.85]},
    )
    y0 = -np.arange(nv, dtype=float)
    off = (np.arange(nc) - (nc - 1) / 2) * min(0.13, 0.8 / max(nc, 1))
    for ax in axes:
        for i in range(nv):
            if i % 2:
                ax.axhspan(y0[i] - 0.5, y0[i] + 0.5, color="0.94", lw=0, zorder=0)
        ax.grid(True, axis="x", alpha=0.3)
    for ax, key, title in (
        (axes[0], "success_rate", "No collision (%)"),
        (axes[1], "mission_success_rate", "Mission success (%)"),
    ):
        for j, c in enumerate(ctrls):
            ms = [_metric(result, v, c) for v in variants]
            ok = [i for i, m in enumerate(ms) if m is not None and m.get(key) is not None]
            if not ok:
                continue
            val = np.array([100.0 * ms[i][key] for i in ok])
            ci = np.array([[100.0 * x for x in ms[i][f"{key}_ci95"]] for i in ok])
            err = np.clip(np.vstack([val - ci[:, 0], ci[:, 1] - val]), 0, None)
            ax.errorbar(
                val,
                y0[ok] - off[j],
                xerr=err,
                fmt=MARKERS.get(c, "o"),
                ms=6,
                color=common.color(c),
                ecolor=common.color(c),
                elinewidth=1.4,
                capsize=2.5,
                label=display_name(c),
                zorder=3,
                gid=f"{key}:{c}",
            )
        ax.set_xlim(-3, 103)
        ax.set_xticks(range(0, 101, 20))
        ax.set_xlabel(title + ", 95% Wilson interval")
        ax.set_title(title, fontsize=11)
    ax = axes[2]
    dv_all = []
    for j, c in enumerate(ctrls):
        ms = [_metric(result, v, c) for v in variants]
        ok = [i for i, m in enumerate(ms) if m is not None and m.get("avg_delta_v_mps") is not None]
        if not ok:
            continue
        val = np.array([ms[i]["avg_delta_v_mps"] for i in ok], dtype=float)
        dv_all.append(val)
        ax.plot(
            val,
            y0[ok] - off[j],
            ls="",
            marker=MARKERS.get(c, "o"),
            ms=6,
            color=common.color(c),
            zorder=3,
            gid=f"avg_delta_v_mps:{c}",
        )
    dv = np.concatenate(dv_all) if dv_all else np.array([1.0])
    common.symlog_axis(ax, "x", dv if (dv > 0).any() else np.array([1.0]), linscale=0.5)
    ax.set_xlim(left=0)
    ax.set_xlabel("mean Δv per episode (m/s, symlog)")
    ax.set_title("Mean Δv (m/s)", fontsize=11)
    ax = axes[3]
    gaps = [result["variants"][v]["acceptance"] for v in variants]
    vals = [0.0 - float(a["gap_pp"]) if a["gap_pp"] is not None else None for a in gaps]
    fin = [x for x in vals if x is not None]
    lo = min([-tol * 2.0] + [x * 1.15 for x in fin])
    hi = max([tol] + [x * 1.15 for x in fin])
    ax.axvspan(
        lo - 100,
        -tol,
        color=common.HIT_COLOR,
        alpha=0.10,
        lw=0,
        zorder=0,
        gid="acceptance:fail_zone",
    )
    ax.axvline(-tol, color=common.HIT_COLOR, lw=1.1, ls="--", gid="acceptance:tolerance")
    ax.axvline(0.0, color="0.3", lw=0.8)
    for i, (x, a) in enumerate(zip(vals, gaps)):
        if x is None:
            ax.text(
                0.5,
                y0[i],
                "PPO or optimal\nnot evaluated",
                ha="center",
                va="center",
                fontsize=8,
                color="0.35",
                transform=ax.get_yaxis_transform(),
            )
            continue
        colr = common.SUCCESS_COLOR if a["passed"] else common.HIT_COLOR
        ax.plot(
            [x],
            [y0[i]],
            ls="",
            marker="o",
            ms=8,
            color=colr,
            zorder=3,
            gid=f"acceptance:{variants[i]}",
        )
        ax.annotate(
            f"{x:+.1f} pp {'pass' if a['passed'] else 'FAIL'}",
            (x, y0[i]),
            xytext=(0, 9),
            textcoords="offset points",
            ha="center",
            fontsize=8,
            color=colr,
        )
    ax.set_xlim(lo, hi)
    ax.set_xlabel(f"PPO − optimal no collision (pp); fail below −{tol:g}")
    ax.set_title(f"Acceptance: PPO within {tol:g} pp of optimal", fontsize=11)
    axes[0].set_yticks(y0, [_label(v, result["variants"][v]) for v in variants], fontsize=8.5)
    axes[0].set_ylim(y0[-1] - 0.6, 0.6)
    handles, labels = axes[0].get_legend_handles_labels()
    if not handles:
        handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="upper center",
        ncols=max(len(handles), 1),
        bbox_to_anchor=(0.5, 1.0),
        fontsize=9,
        frameon=False,
    )
    fig.suptitle(_title(result) + "; bars: 95% Wilson intervals", fontsize=12, y=1.04)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- outputs
def write_report(result: Mapping[str, Any], out_dir: str | Path, dpi: int) -> list[Path]:
    """table.{md,tex,csv} and figures/robustness.{png,svg} into `out_dir`."""
    from satavoid.reporting.figures import common

    out = Path(out_dir)
    paths = [
        atomic_write_text(out / "table.md", to_markdown(result)),
        atomic_write_text(out / "table.tex", to_latex(result)),
        atomic_write_csv(table_frame(result), out / "table.csv"),
    ]
    paths += common.save(figure(result), out / "figures", "robustness", dpi)
    return paths
