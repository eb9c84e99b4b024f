"""Result tables from reports/metrics.json: Markdown, LaTeX (booktabs) and CSV.

The CSV holds the raw numbers exactly as in metrics.json (rates as fractions), the Markdown
and LaTeX the formatted ones (rates in percent). Controllers missing from metrics.json are
left out; the caller notes them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from satavoid.config import CONTROLLER_KEYS
from satavoid.fileio import atomic_write_text
from satavoid.reporting import paper

DISPLAY_NAMES: dict[str, str] = {
    "ppo": "PPO",
    "dqn": "DQN",
    "rule_based": "Rule-based",
    "impulsive": "Impulsive",
    "no_action": "No-action",
    "optimal": "Optimal (min-dv)",
}

SUCCESS_NOTE = ("Success rate = share of episodes without a collision (the paper's Table 1 "
                "sense: fuel-depleted and timed-out episodes count as successes); the "
                "terminations table splits the outcomes.")


def display_name(key: str) -> str:
    return DISPLAY_NAMES.get(key, key)


def order_controllers(keys: Iterable[str]) -> list[str]:
    """Known controllers in the canonical order, then any others alphabetically."""
    keys = set(keys)
    known = [k for k in CONTROLLER_KEYS if k in keys]
    return known + sorted(keys - set(known))


# --------------------------------------------------------------------------- file helpers
def atomic_write_csv(df: pd.DataFrame, path: str | Path) -> Path:
    return atomic_write_text(path, df.to_csv(index=False, lineterminator="\n"))


# --------------------------------------------------------------------------- formatting
def _missing(x: Any) -> bool:
    return x is None or (isinstance(x, float) and not math.isfinite(x))


def _sci_parts(x: float, digits: int = 2) -> tuple[str, int]:
    mant, exp = f"{x:.{digits}e}".split("e")
    return mant, int(exp)


def fmt_md(x: Any, kind: str) -> str:
    """Human formatting for Markdown. kinds: rate, pp, count, f1, f2, f3, sci, ci."""
    if kind == "ci":
        if _missing(x) or x is None or len(x) != 2 or any(_missing(v) for v in x):
            return "—"
        return f"[{100 * x[0]:.1f}, {100 * x[1]:.1f}]%"
    if _missing(x):
        return "—"
    x = float(x)
    if kind == "rate":
        return f"{100 * x:.2f}%"
    if kind == "pp":
        return f"{100 * x:+.2f} pp"
    if kind == "count":
        return f"{int(round(x)):,}"
    if kind == "signed":
        return _num(x, signed=True)
    if kind == "sci":
        return _num(x)
    digits = {"f0": 0, "f1": 1, "f2": 2, "f3": 3}[kind]
    return f"{x:,.{digits}f}"


def _num(x: float, signed: bool = False) -> str:
    if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-2):
        mant, exp = _sci_parts(x)
        if signed and x > 0:
            mant = "+" + mant
        return f"{mant}e{exp}"
    return f"{x:+,.2f}" if signed else f"{x:,.2f}"


def fmt_tex(x: Any, kind: str) -> str:
    if kind == "ci":
        if _missing(x) or x is None or len(x) != 2 or any(_missing(v) for v in x):
            return "--"
        return f"[{100 * x[0]:.1f}, {100 * x[1]:.1f}]\\%"
    if _missing(x):
        return "--"
    xf = float(x)
    if kind in ("sci", "signed") and xf != 0 and (abs(xf) >= 1e5 or abs(xf) < 1e-2):
        mant, exp = _sci_parts(xf)
        if kind == "signed" and xf > 0:
            mant = "+" + mant
        return f"${mant}\\times10^{{{exp}}}$"
    s = fmt_md(x, kind)
    return s.replace(",", "{,}").replace("%", "\\%").replace("−", "-")


def tex_escape(s: str) -> str:
    out = s
    for a, b in (("\\", "\\textbackslash{}"), ("&", "\\&"), ("%", "\\%"), ("$", "\\$"),
                 ("#", "\\#"), ("_", "\\_"), ("{", "\\{"), ("}", "\\}")):
        out = out.replace(a, b)
    return out.replace("Δv", "$\\Delta v$").replace("−", "-")


# --------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Column:
    key: str  # column of the raw frame
    header: str  # Markdown header (may hold Δv)
    kind: str  # formatting kind
    tex_header: str | None = None


@dataclass
class Table:
    name: str
    title: str
    raw: pd.DataFrame  # CSV content: raw numbers
    columns: Sequence[Column]  # displayed columns (Markdown/LaTeX)
    label_column: str = "name"
    notes: list[str] = field(default_factory=list)
    cell: Callable[[pd.Series, Column, str], str] | None = None  # custom formatting

    def _cell(self, row: pd.Series, col: Column, fmt: str) -> str:
        if self.cell is not None:
            return self.cell(row, col, fmt)
        v = row[col.key]
        return fmt_md(v, col.kind) if fmt == "md" else fmt_tex(v, col.kind)

    def to_markdown(self) -> str:
        heads = ["Controller" if self.label_column == "name" else self.label_column]
        heads += [c.header for c in self.columns]
        lines = [f"**{self.title}**", "", "| " + " | ".join(heads) + " |",
                 "|" + "|".join([":---"] + ["---:"] * len(self.columns)) + "|"]
        for _, row in self.raw.iterrows():
            cells = [str(row[self.label_column])]
            cells += [self._cell(row, c, "md") for c in self.columns]
            lines.append("| " + " | ".join(cells) + " |")
        if self.raw.empty:
            lines.append("| (no controller evaluated) |" + " |" * len(self.columns))
        for n in self.notes:
            lines += ["", f"_{n}_"]
        return "\n".join(lines) + "\n"

    def to_latex(self) -> str:
        spec = "@{}l" + "r" * len(self.columns) + "@{}"
        heads = ["\\textbf{Controller}"]
        heads += [f"\\textbf{{{c.tex_header or tex_escape(c.header)}}}" for c in self.columns]
        lines = [
            "% generated by satavoid.reporting (report stage); needs \\usepackage{booktabs}",
            "\\begin{table*}[t]",
            "\\centering",
            f"\\caption{{{tex_escape(self.title)}}}",
            f"\\label{{tab:{self.name}}}",
            f"\\begin{{tabular}}{{{spec}}}",
            "\\toprule",
            " & ".join(heads) + " \\\\",
            "\\midrule",
        ]
        for _, row in self.raw.iterrows():
            cells = [tex_escape(str(row[self.label_column]))]
            cells += [self._cell(row, c, "tex") for c in self.columns]
            lines.append(" & ".join(cells) + " \\\\")
        lines += ["\\bottomrule", "\\end{tabular}"]
        for n in self.notes:
            lines.append(f"\\par\\smallskip\\footnotesize {tex_escape(n)}")
        lines += ["\\end{table*}", ""]
        return "\n".join(lines)

    def write(self, out_dir: str | Path) -> list[Path]:
        out_dir = Path(out_dir)
        return [
            atomic_write_text(out_dir / f"{self.name}.md", self.to_markdown()),
            atomic_write_text(out_dir / f"{self.name}.tex", self.to_latex()),
            atomic_write_csv(self.raw, out_dir / f"{self.name}.csv"),
        ]


# --------------------------------------------------------------------------- builders
def _get(d: Mapping[str, Any], dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _float(x: Any) -> float:
    return float("nan") if _missing(x) else float(x)


PERFORMANCE_COLUMNS = (
    Column("episodes", "Episodes", "count"),
    Column("mission_success_rate", "Mission success", "rate"),
    Column("mission_success_rate_ci95", "Mission 95% CI", "ci"),
    Column("collision_rate", "Collision rate", "rate"),
    Column("collisions", "Collisions", "count"),
    Column("success_rate", "Success rate", "rate"),
    Column("success_rate_ci95", "Success 95% CI", "ci"),
    Column("avg_reward", "Avg reward", "sci"),
    Column("avg_steps", "Avg steps", "f2"),
    Column("avg_delta_v_mps", "Avg Δv (m/s)", "f3"),
    Column("avg_min_distance_m", "Avg min dist (m)", "f2"),
    Column("fuel_used_kg", "Fuel used (kg)", "f3"),
    Column("dv_bound_mps_mean", "Δv bound (m/s)", "f3"),
    Column("dv_efficiency", "Δv efficiency (bound/Δv)", "f3"),
)


def performance_table(metrics: Mapping[str, Mapping[str, Any]]) -> Table:
    rows = []
    for key in order_controllers(metrics):
        m = metrics[key]
        ci = m.get("success_rate_ci95") or [None, None]
        row: dict[str, Any] = {"controller": key, "name": display_name(key)}
        mci = m.get("mission_success_rate_ci95") or [None, None]
        for c in PERFORMANCE_COLUMNS:
            if c.key == "success_rate_ci95":
                row["success_rate_ci95_lo"] = _float(ci[0])
                row["success_rate_ci95_hi"] = _float(ci[1])
            elif c.key == "mission_success_rate_ci95":
                row["mission_success_rate_ci95_lo"] = _float(mci[0])
                row["mission_success_rate_ci95_hi"] = _float(mci[1])
            elif c.kind == "count":
                v = m.get(c.key)
                row[c.key] = None if v is None else int(v)
            else:
                row[c.key] = _float(m.get(c.key))
        rows.append(row)
    raw = pd.DataFrame(rows, columns=["controller", "name", "episodes", "mission_success_rate",
                                      "mission_success_rate_ci95_lo",
                                      "mission_success_rate_ci95_hi", "collision_rate",
                                      "collisions", "success_rate", "success_rate_ci95_lo",
                                      "success_rate_ci95_hi", "avg_reward", "avg_steps",
                                      "avg_delta_v_mps", "avg_min_distance_m", "fuel_used_kg",
                                      "dv_bound_mps_mean", "dv_efficiency"])

    def cell(row: pd.Series, col: Column, fmt: str) -> str:
        v: Any = (row[col.key] if col.kind != "ci" else
                  (row[f"{col.key}_lo"], row[f"{col.key}_hi"]))
        return fmt_md(v, col.kind) if fmt == "md" else fmt_tex(v, col.kind)

    return Table(
        name="performance",
        title="Agent performance (deterministic evaluation)",
        raw=raw,
        columns=PERFORMANCE_COLUMNS,
        cell=cell,
        notes=["Mission success = no collision, inside the station-keeping tolerance at "
               "the end and fuel left (the outcome `success`): what an operator counts. "
               + SUCCESS_NOTE + " 95% CI: Wilson score interval.",
               "Δv bound: per-episode lower bound on the delta-v needed to clear r_eff; "
               "Δv efficiency: mean of bound / Δv over successful episodes (1 = optimal)."],
    )


TERMINATION_COLUMNS = (
    Column("episodes", "Episodes", "count"),
    Column("success", "Success", "count"),
    Column("collision", "Collision", "count"),
    Column("fuel_depleted", "Fuel depleted", "count"),
    Column("timeout", "Timeout", "count"),
)


def terminations_table(metrics: Mapping[str, Mapping[str, Any]]) -> Table:
    rows = []
    for key in order_controllers(metrics):
        m = metrics[key]
        t = m.get("terminations") or {}
        rows.append({"controller": key, "name": display_name(key),
                     "episodes": m.get("episodes"),
                     **{c.key: t.get(c.key) for c in TERMINATION_COLUMNS[1:]}})
    raw = pd.DataFrame(rows, columns=["controller", "name"] + [c.key for c in
                                                               TERMINATION_COLUMNS])
    return Table(
        name="terminations",
        title="Termination counts (deterministic evaluation)",
        raw=raw,
        columns=TERMINATION_COLUMNS,
        notes=["success: survived every step within the station-keeping tolerance; "
               "collision: separation below r_eff; fuel depleted: tank empty before the "
               "end; timeout: survived but outside the station-keeping tolerance."],
    )


REWARD_COLUMNS = (
    Column("survival", "Survival", "sci"),
    Column("distance", "Distance", "sci"),
    Column("closing", "Closing", "sci"),
    Column("milestone", "Milestone", "sci"),
    Column("delta_v_penalty", "Δv penalty", "sci"),
    Column("cumulative_penalty", "Cumulative penalty", "sci"),
    Column("projected_miss", "Projected miss", "sci"),
    Column("collision", "Collision", "sci"),
    Column("total", "Total", "sci"),
)


def reward_components_table(metrics: Mapping[str, Mapping[str, Any]]) -> Table:
    rows = []
    for key in order_controllers(metrics):
        rc = metrics[key].get("reward_components") or {}
        rows.append({"controller": key, "name": display_name(key),
                     **{c.key: _float(rc.get(c.key)) for c in REWARD_COLUMNS}})
    raw = pd.DataFrame(rows, columns=["controller", "name"] + [c.key for c in REWARD_COLUMNS])
    return Table(
        name="reward_components",
        title="Mean reward components per episode (evaluation coefficients)",
        raw=raw,
        columns=REWARD_COLUMNS,
        notes=["Means over episodes of each component's sum over the episode; the "
               "components add up to the total."],
    )


def paper_comparison_table(metrics: Mapping[str, Mapping[str, Any]]) -> Table:
    """Ours next to the paper's published numbers, per controller and metric.

    Termination counts are compared as shares of the episodes (ours may not be 1,000
    episodes); rate differences are in percentage points.
    """
    rows = []
    for key in order_controllers(set(metrics) & set(paper.paper_controllers())):
        m = metrics[key]
        n = m.get("episodes") or 0
        for metric, label, unit, kind in paper.COMPARED_METRICS:
            ours = _get(m, metric)
            theirs = paper.paper_value(key, metric)
            if kind == "count":  # termination counts -> shares
                ours = None if ours is None or not n else float(ours) / n
                theirs = None if theirs is None else theirs / paper.PAPER_EPISODES
                unit = "share of episodes"
                kind = "rate"
            ours_f, theirs_f = _float(ours), _float(theirs)
            diff = ours_f - theirs_f
            rel = diff / abs(theirs_f) if theirs_f not in (0.0,) and math.isfinite(
                theirs_f) else float("nan")
            rows.append({"controller": key, "name": display_name(key), "metric": metric,
                         "label": label, "unit": unit, "kind": kind, "ours": ours_f,
                         "paper": theirs_f, "difference": diff, "relative_difference": rel})
    raw = pd.DataFrame(rows, columns=["controller", "name", "metric", "label", "unit", "kind",
                                      "ours", "paper", "difference", "relative_difference"])
    columns = (
        Column("label", "Metric", "text"),
        Column("ours", "Ours", "value"),
        Column("paper", "Paper", "value"),
        Column("difference", "Difference (ours − paper)", "diff"),
    )

    def cell(row: pd.Series, col: Column, fmt: str) -> str:
        f = fmt_md if fmt == "md" else fmt_tex
        kind = row["kind"]
        if col.key == "label":
            unit = row["unit"]
            text = row["label"] + (f" ({unit})" if unit and unit not in ("%",) else "")
            return text if fmt == "md" else tex_escape(text)
        v = row[col.key]
        if col.key == "difference":
            if kind == "rate":
                return f(v, "pp")
            return f(v, "signed")
        return f(v, "rate" if kind == "rate" else "sci")

    missing = sorted(set(paper.paper_controllers()) - set(metrics))
    notes = [f"Paper: {paper.PAPER_EPISODES:,} episodes per policy (IEEE Access 2026, Tables "
             "'Agent Performance' and 'Termination counts'). Rates in percent, their "
             "differences in percentage points; termination counts compared as shares."]
    if missing:
        notes.append("Not evaluated here, so not compared: "
                     + ", ".join(display_name(k) for k in missing) + ".")
    extra = sorted(set(metrics) - set(paper.paper_controllers()))
    if extra:
        notes.append("Not in the paper: " + ", ".join(display_name(k) for k in extra) + ".")
    return Table(name="paper_comparison", title="Comparison with the paper's published results",
                 raw=raw, columns=columns, cell=cell, notes=notes)


RISK_COLUMNS = (
    Column("pc_initial_mean", "Pc no action (mean)", "sci"),
    Column("pc_final_mean", "Pc flown (mean)", "sci"),
    Column("pc_final_max", "Pc flown (max)", "sci"),
    Column("residual_risk_sum", "Residual risk (sum of Pc)", "sci"),
)


def risk_table(metrics: Mapping[str, Mapping[str, Any]]) -> Table:
    rows = []
    for key in order_controllers(metrics):
        m = metrics[key]
        rows.append({"controller": key, "name": display_name(key),
                     **{c.key: _float(m.get(c.key)) for c in RISK_COLUMNS}})
    raw = pd.DataFrame(rows, columns=["controller", "name"] + [c.key for c in RISK_COLUMNS])
    return Table(
        name="risk",
        title="Collision probability (2-D Pc, Foster) of the planned and the flown trajectories",
        raw=raw,
        columns=RISK_COLUMNS,
        notes=["Pc no action: the planned threats' Pc at the first decision; Pc flown: the Pc "
               "of the trajectory the controller flew, at each object's closest approach, with "
               "the propagated covariances (risk.classes; docs/risk.md); residual risk: the "
               "sum of the flown Pc over the episodes (expected collisions)."],
    )


def build_tables(metrics: Mapping[str, Mapping[str, Any]]) -> list[Table]:
    return [performance_table(metrics), terminations_table(metrics),
            reward_components_table(metrics), risk_table(metrics),
            paper_comparison_table(metrics)]
