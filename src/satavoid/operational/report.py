"""The operational profile's report (DVC stage evaluate_operational): metrics, tables,
figures and sample CDMs under reports/operational/.

`run_stage(params)` evaluates `params.operational.events` events with the classical
controllers (`evaluate.evaluate`), then writes, into a temporary folder swapped in whole
(`fileio.replace_path`):
- metrics.json: {"info": {...}, "controllers": every metric with its 95 % interval};
- headline.json: {"operational": {controller: compact headline set}} (`dvc metrics`);
- table.md / table.csv / table.tex: the metrics per controller (`reporting.tables.Table`;
  the CSV holds the raw numbers, rates as fractions, intervals as *_ci95_lo / *_ci95_hi);
- figures/ (PNG + SVG at report.dpi): dv_vs_risk (delta-v vs pc_final per controller with
  the pc_threshold / pc_target lines), decision_times (manoeuvres per CDM time before TCA,
  per controller), pc_evolution (no-action Pc along the CDM sequence of the sample events,
  each controller's manoeuvre times and its flown pc_final at TCA);
- cdm/: the CDM sequence of the sample events as CCSDS KVN (`cdm_out`).
Sample events (report.sample_episodes of them): picked from the records by a fixed rule
(`sample_events`). Nothing depends on the wall clock or the host: the same params give
byte-identical JSON and CSV (the run time is printed, not written).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from satavoid.fileio import atomic_write_json, fix_modes, remove_path, remove_stale, replace_path
from satavoid.operational import scenario as S
from satavoid.operational.cdm_out import write_event_cdms
from satavoid.operational.evaluate import CLASSICAL, evaluate, metrics
from satavoid.reporting.tables import (
    Column,
    Table,
    display_name,
    fmt_md,
    fmt_tex,
    order_controllers,
)

PROFILE = "operational"
PC_FLOOR = 1e-12  # log-axis floor of the figures (Pc below it is drawn at it)
NAMES = {"optimal": "Oracle (final CDM)", "rule_final_cdm": "Rule at the final CDM"}


def name(key: str) -> str:
    return NAMES.get(key, display_name(key))


def sci(x: float) -> str:
    """1e-4, 2.5e-5: a threshold as people write it."""
    m, e = f"{float(x):.2e}".split("e")
    return f"{m.rstrip('0').rstrip('.')}e{int(e)}"


# --------------------------------------------------------------------------- samples
def sample_events(records: Mapping[str, Mapping[str, np.ndarray]], cfg, n: int) -> list[int]:
    """n event numbers for the Pc-evolution figure and the CDM files, by a fixed rule:
    the first event the rule manoeuvres on, the first the rule leaves above pc_threshold
    (a missed event), the first false alarm (an impulsive manoeuvre with a no-action final
    Pc below pc_threshold), the first event no controller manoeuvres on, then the first
    events not yet picked; a kind that does not occur (or whose controller is not
    evaluated) is skipped."""
    rec = next(iter(records.values()))
    ev = rec["event"]
    man = {c: r["manoeuvres"] > 0 for c, r in records.items()}
    cand = []
    if "rule_based" in man:
        cand.append(man["rule_based"])
        cand.append(records["rule_based"]["pc_final"] > cfg.pc_threshold)
    if "impulsive" in man:
        cand.append(man["impulsive"] & (rec["pc_final_no_action"] < cfg.pc_threshold))
    cand.append(~np.any(list(man.values()), axis=0))
    picked: list[int] = []
    for mask in cand:
        for i in np.flatnonzero(mask):
            if int(ev[i]) not in picked:
                picked.append(int(ev[i]))
                break
        if len(picked) == n:
            return picked
    for e in ev:
        if len(picked) == n:
            break
        if int(e) not in picked:
            picked.append(int(e))
    return picked


# --------------------------------------------------------------------------- tables
def _ci(x: Any) -> tuple[Any, Any]:
    ci = (x or {}).get("ci95") or [None, None]
    return ci[0], ci[1]


def table_frame(m: Mapping[str, Mapping[str, Any]]) -> pd.DataFrame:
    """One row per controller, raw numbers (rates as fractions) with *_ci95_lo/_hi."""
    rows = []
    for c in order_controllers(m):
        x = m[c]
        row: dict[str, Any] = {"controller": c, "name": name(c), "events": x["events"],
                               "collisions": x["collisions"]["count"]}
        for key, src in (("collision_rate", "collisions"), ("missed_event_rate",
                         "missed_events"), ("unnecessary_manoeuvre_rate",
                         "unnecessary_manoeuvres"), ("manoeuvre_rate", "manoeuvre_rate"),
                         ("box_violation_rate", "box_violations")):
            row[key] = x[src]["rate"]
            row[f"{key}_ci95_lo"], row[f"{key}_ci95_hi"] = _ci(x[src])
        for key, src in (("pc_final_mean", "pc_final_mean"), ("manoeuvre_count_mean",
                         "manoeuvre_count"), ("lead_time_h_mean", "lead_time_h"),
                         ("dv_cmps_mean", "dv_cmps"), ("dv_cmps_per_manoeuvring_event_mean",
                         "dv_cmps_per_manoeuvring_event")):
            row[key] = x[src]["mean"]
            row[f"{key}_ci95_lo"], row[f"{key}_ci95_hi"] = _ci(x[src])
            if key == "pc_final_mean":
                row["pc_final_max"] = x["pc_final_max"]
        r = x.get("dv_ratio_to_oracle")
        row["dv_ratio_to_oracle"] = None if r is None else r["ratio"]
        row["dv_ratio_to_oracle_ci95_lo"], row["dv_ratio_to_oracle_ci95_hi"] = _ci(r)
        rows.append(row)
    return pd.DataFrame(rows)


def _fmt(x: Any, kind: str, fmt: str) -> str:
    return fmt_md(x, kind) if fmt == "md" else fmt_tex(x, kind)


def _cell(row: pd.Series, col: Column, fmt: str) -> str:
    """'value [lo, hi]' for the interval kinds 'ci:<kind>', else the plain formatting."""
    if not col.kind.startswith("ci:"):
        return _fmt(row[col.key], col.kind, fmt)
    kind = col.kind[3:]
    v, lo, hi = row[col.key], row[f"{col.key}_ci95_lo"], row[f"{col.key}_ci95_hi"]
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "—" if fmt == "md" else "--"
    if kind == "rate":  # percent once, after the interval
        pct = "%" if fmt == "md" else "\\%"
        return f"{100 * v:.2f} [{100 * lo:.2f}, {100 * hi:.2f}]{pct}"
    return f"{_fmt(v, kind, fmt)} [{_fmt(lo, kind, fmt)}, {_fmt(hi, kind, fmt)}]"


TABLE_COLUMNS = (
    Column("events", "Events", "count"),
    Column("collisions", "Collisions", "count"),
    Column("collision_rate", "Collision rate", "ci:rate"),
    Column("pc_final_mean", "Mean pc_final", "ci:sci"),
    Column("pc_final_max", "Max pc_final", "sci"),
    Column("missed_event_rate", "Missed (pc_final > 1e-4)", "ci:rate"),
    Column("unnecessary_manoeuvre_rate", "Unnecessary manoeuvres", "ci:rate"),
    Column("manoeuvre_rate", "Manoeuvring events", "ci:rate"),
    Column("lead_time_h_mean", "Lead time (h)", "ci:f1"),
    Column("dv_cmps_mean", "Δv per event (cm/s)", "ci:sci"),
    Column("dv_cmps_per_manoeuvring_event_mean", "Δv per manoeuvre event (cm/s)", "ci:sci"),
    Column("dv_ratio_to_oracle", "Δv / oracle", "ci:f2"),
    Column("box_violation_rate", "Box violations", "ci:rate"),
)


def metrics_table(m: Mapping[str, Mapping[str, Any]], cfg, events: int) -> Table:
    thr = sci(cfg.pc_threshold)
    cols = [Column(c.key, c.header.replace("1e-4", thr), c.kind) for c in TABLE_COLUMNS]
    notes = [
        "95% intervals: Wilson (rates), Student t (means), paired bootstrap over events (Δv "
        "ratio to the oracle; the same resamples for every controller). pc_final: the flown "
        "trajectory's Pc on the final CDM. Missed: "
        f"pc_final > {thr}; unnecessary: manoeuvred although the no-action final-CDM Pc "
        f"was below {thr}; lead time: of the first manoeuvre, manoeuvring events only.",
    ]
    return Table("table", f"Operational profile: {events:,} events, "
                 f"{cfg.thruster} thruster", table_frame(m), cols, notes=notes, cell=_cell)


HEADLINE = (("collisions", "collisions", "count"), ("missed_event_rate", "missed_events",
            "rate"), ("unnecessary_manoeuvre_rate", "unnecessary_manoeuvres", "rate"),
            ("manoeuvre_rate", "manoeuvre_rate", "rate"), ("pc_final_mean", "pc_final_mean",
            "mean"), ("pc_final_max", "pc_final_max", None), ("dv_cmps_mean", "dv_cmps",
            "mean"), ("lead_time_h_mean", "lead_time_h", "mean"), ("box_violations",
            "box_violations", "count"))


def _round(x: Any) -> Any:
    return None if x is None else float(f"{float(x):.6g}")


def headline(m: Mapping[str, Mapping[str, Any]]) -> dict:
    """{"operational": {controller: {key: value}}}: the compact set `dvc metrics` shows
    (6 significant digits; counts as integers)."""
    out = {}
    for c in order_controllers(m):
        x, h = m[c], {}
        for key, src, part in HEADLINE:
            v = x[src] if part is None else x[src][part]
            h[key] = int(v) if part == "count" else _round(v)
        r = x.get("dv_ratio_to_oracle")
        h["dv_ratio_to_oracle"] = None if r is None else _round(r["ratio"])
        out[c] = h
    return {PROFILE: out}


# --------------------------------------------------------------------------- figures
def _plt():
    from satavoid.reporting.figures import common

    return common, common.plt


def fig_dv_vs_risk(records, cfg):
    """delta-v (cm/s, symlog: 0 = no manoeuvre) vs pc_final, one panel per controller."""
    common, plt = _plt()
    keys = order_controllers(records)
    ncol = 2 if len(keys) > 1 else 1
    nrow = int(np.ceil(len(keys) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.9 * nrow), sharex=True,
                             sharey=True, squeeze=False)
    dv_all = np.concatenate([records[k]["dv_mps"] * 100.0 for k in keys])
    pos = dv_all[dv_all > 0]
    hi_x = float(pos.max()) * 2.0 if len(pos) else 1.0
    pmin = min(float(np.min(records[k]["pc_final"])) for k in keys)
    for ax, k in zip(axes.flat, keys):
        r = records[k]
        dv = r["dv_mps"] * 100.0
        pc = np.maximum(r["pc_final"], PC_FLOOR)
        man = dv > 0
        ax.scatter(dv[~man], pc[~man], s=5, alpha=0.35, lw=0, color="0.55",
                   label=f"no manoeuvre ({int((~man).sum()):,})", rasterized=True)
        ax.scatter(dv[man], pc[man], s=7, alpha=0.6, lw=0, color=common.color(k),
                   label=f"manoeuvred ({int(man.sum()):,})", rasterized=True)
        ax.axhline(cfg.pc_threshold, color=common.HIT_COLOR, lw=1.2, ls="--",
                   label=f"threshold {sci(cfg.pc_threshold)}", gid="pc_threshold")
        ax.axhline(cfg.pc_target, color=common.THRUST_COLOR, lw=1.2, ls=":",
                   label=f"target {sci(cfg.pc_target)}", gid="pc_target")
        above = int(np.sum(r["pc_final"] > cfg.pc_threshold))
        ax.set_title(f"{name(k)}: {above} of {len(dv):,} above {sci(cfg.pc_threshold)}",
                     fontsize=10)
        ax.set_yscale("log")
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(loc="lower left", fontsize=7, framealpha=0.85)
    for ax in axes.flat[len(keys):]:
        ax.set_visible(False)
    ax0 = axes.flat[0]
    lin = common.symlog_axis(ax0, "x", pos if len(pos) else np.array([1.0]), linscale=1.0)
    ax0.set_xlim(-0.6 * lin, hi_x)
    # 0, then the decades from 10 x the linear threshold (its own label would touch 0's)
    e0, e1 = int(round(np.log10(lin))) + 1, int(np.floor(np.log10(hi_x)))
    ax0.set_xticks([0.0] + [10.0**e for e in range(e0, e1 + 1)])
    ax0.set_ylim(max(PC_FLOOR, pmin) / 3.0, 0.3)
    for ax in axes[-1]:
        ax.set_xlabel("delta-v (cm/s, symlog: 0 = no manoeuvre)")
    for ax in axes[:, 0]:
        ax.set_ylabel(f"residual risk pc_final\n(below {sci(PC_FLOOR)} drawn at it)")
    n = len(records[keys[0]]["event"])
    fig.suptitle(f"Delta-v vs residual risk, {n:,} operational events", fontsize=11)
    fig.tight_layout()
    return fig


def cutoff_edge_h(cfg) -> float:
    """Where the decision-time figure's 'after the cut-off' band starts (hours before
    TCA): just after the bars of the cut-off CDM (bar groups span 0.8 CDM intervals)."""
    return cfg.rule_cutoff_h - 0.45 * cfg.cdm_interval_h


def fig_decision_times(records, cfg, tl):
    """Manoeuvres per CDM time before TCA (decisions happen only at CDM times), per
    controller, as grouped bars; the rule's cut-off marked."""
    common, plt = _plt()
    keys = order_controllers(records)
    lead_h = (tl.t_tca_s - tl.t_cdm_s) / 3600.0  # (K,)
    fig, ax = plt.subplots(figsize=(10, 4.2))
    width = cfg.cdm_interval_h * 0.8 / max(len(keys), 1)
    ymax = 1
    for i, k in enumerate(keys):
        dv = records[k]["dv_cdm_mps"]  # (N, K, 3)
        counts = (np.linalg.norm(dv, axis=-1) > 0).sum(axis=0)
        ymax = max(ymax, int(counts.max()))
        x = lead_h + (i - (len(keys) - 1) / 2) * width
        ax.bar(x, counts, width=width, color=common.color(k),
               label=f"{name(k)} ({int(counts.sum()):,} manoeuvres)", gid=f"bars_{k}")
    # after the rule's cut-off: right of the group of bars at the cut-off CDM
    ax.axvspan(cutoff_edge_h(cfg), 0.0, color="0.85", alpha=0.6, lw=0,
               label=f"after the rule's {cfg.rule_cutoff_h:g} h cut-off", gid="rule_cutoff")
    ax.set_xlim(tl.t_tca_s / 3600.0 + cfg.cdm_interval_h, 0)
    ax.set_xticks(lead_h[::3] if len(lead_h) > 12 else lead_h)
    ax.set_yscale("symlog", linthresh=1, linscale=0.5)
    ax.set_ylim(0, ymax * 6)
    ax.yaxis.set_major_formatter(common.FuncFormatter(lambda v, _: common.fmt_num(v)))
    ax.set_xlabel("decision time: hours before TCA (one CDM every "
                  f"{cfg.cdm_interval_h:g} h)")
    ax.set_ylabel("manoeuvres (symlog)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", ncols=min(3, len(keys) + 1))
    n = len(records[keys[0]]["event"])
    ax.set_title(f"When the controllers manoeuvre, {n:,} operational events", fontsize=11)
    fig.tight_layout()
    return fig


def fig_pc_evolution(ev, records, cfg):
    """One panel per sample event: no-action Pc per CDM vs hours before TCA, the
    thresholds, each controller's manoeuvre times (markers on the Pc curve) and its flown
    pc_final (at TCA)."""
    common, plt = _plt()
    keys = order_controllers(records)
    tl = ev.tl
    lead_h = (tl.t_tca_s - tl.t_cdm_s) / 3600.0
    pos = {int(e): i for i, e in enumerate(records[keys[0]]["event"])}
    n = ev.n
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.9 * n), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        e = int(ev.index[j])
        i = pos[e]
        pc = np.maximum(ev.pc[j], PC_FLOOR)
        ax.plot(lead_h, pc, "-o", color="0.3", ms=3, lw=1.2, label="no-action Pc per CDM",
                gid="pc_curve")
        ax.axhline(cfg.pc_threshold, color=common.HIT_COLOR, lw=1, ls="--",
                   label=f"threshold {sci(cfg.pc_threshold)}", gid="pc_threshold")
        ax.axhline(cfg.pc_target, color=common.THRUST_COLOR, lw=1, ls=":",
                   label=f"target {sci(cfg.pc_target)}", gid="pc_target")
        for m, k in enumerate(keys):
            r = records[k]
            burns = np.flatnonzero(np.linalg.norm(r["dv_cdm_mps"][i], axis=-1) > 0)
            dv_cm = float(r["dv_mps"][i]) * 100.0
            lab = f"{name(k)}: " + (f"{dv_cm:.3g} cm/s" if len(burns) else "no burn")
            if len(burns):
                ax.scatter(lead_h[burns], pc[burns], s=110 - 22 * m, marker="v",
                           facecolor="none", edgecolor=common.color(k), lw=1.6, zorder=5,
                           gid=f"burn_{k}")
            # the flown pc_final just after TCA, one column per controller (no overlap)
            ax.scatter([-1.5 * (m + 1)], [max(float(r["pc_final"][i]), PC_FLOOR)], s=40,
                       marker="D",
                       color=common.color(k), zorder=6, label=lab, gid=f"final_{k}")
        ax.set_yscale("log")
        ax.set_ylim(max(PC_FLOOR, min(pc.min(), *(records[k]["pc_final"][i] for k in keys)))
                    / 5.0, max(1e-2, pc.max() * 5.0))
        ax.grid(True, which="major", alpha=0.3)
        ax.set_ylabel(f"Pc (below {sci(PC_FLOOR)}\ndrawn at it)")
        m_j = int(ev.n_threats[j])
        if m_j > 1:  # several threats: each threat's own Pc curve, the combined one above
            for i in range(m_j):
                ax.plot(lead_h, np.maximum(ev.pc_threat[j, i], PC_FLOOR), ":", lw=0.9,
                        color="0.55", label=f"threat {i + 1} Pc" if i == 0 else None,
                        gid=f"pc_threat_{i + 1}")
            speeds = ", ".join(f"{x:.3g}" for x in ev.speed_mps[j, :m_j])
            ax.set_title(f"event {e}: {m_j} threats, relative speeds {speeds} m/s, final-CDM "
                         f"no-action combined Pc {ev.pc[j, -1]:.2g}", fontsize=9.5)
        else:
            ax.set_title(f"event {e}: relative speed {ev.speed_mps[j, 0]:.3g} m/s, final-CDM "
                         f"no-action Pc {ev.pc[j, -1]:.2g}", fontsize=9.5)
        ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax = axes[-1, 0]
    ax.set_xlim(tl.t_tca_s / 3600.0 + 4, -1.5 * (len(keys) + 1))
    for a in axes[:, 0]:
        a.axvline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("hours before TCA (▽ a controller's manoeuvre at that CDM; ◆ right of "
                  "TCA: its flown pc_final)")
    fig.suptitle("Pc along the CDM sequence of sample events", fontsize=11)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- stage
def write_outputs(out: Path, params, records, m: dict, info: dict, samples_ev) -> None:
    """Every output of the report into the folder `out` (which the caller swaps in)."""
    common, _ = _plt()
    cfg = params.operational
    atomic_write_json(out / "metrics.json", {"info": info, "controllers": m})
    atomic_write_json(out / "headline.json", headline(m))
    metrics_table(m, cfg, info["events"]).write(out)
    fig_dir, dpi = out / "figures", params.report.dpi
    common.save(fig_dv_vs_risk(records, cfg), fig_dir, "dv_vs_risk", dpi)
    common.save(fig_decision_times(records, cfg, S.timeline(cfg)), fig_dir, "decision_times",
                dpi)
    common.save(fig_pc_evolution(samples_ev, records, cfg), fig_dir, "pc_evolution", dpi)
    write_event_cdms(cfg, samples_ev, out / "cdm", params.risk.cdm.originator)


def learned_controllers(params, names: Sequence[str], models: dict | None = None) -> dict:
    """{name: fn(ev) -> ECI burns} of the learned controllers among `names` (ppo, dqn):
    each loads models[name] (default models/operational/<name>/model.zip) after its spec
    check (`operational.train.check_spec`)."""
    from satavoid.operational.train import ALGOS, load_policy, policy_burns

    out = {}
    for c in names:
        if c not in ALGOS:
            continue
        path = Path((models or {}).get(c) or params.path(f"models/operational/{c}/model.zip"))
        if not path.is_file():
            raise FileNotFoundError(f"operational controller {c!r}: no model at {path}; train "
                                    f"it with `dvc repro train_operational_{c}` (or drop it "
                                    "from operational.learned.controllers)")
        model = load_policy(path, params, c)
        out[c] = (lambda m, a: (lambda ev: policy_burns(m, a, params, ev)))(model, c)
    return out


def run_stage(params, out_dir: str | Path | None = None, n_events: int | None = None,
              controllers: Sequence[str] = CLASSICAL, progress: bool = True,
              models: dict | None = None) -> dict:
    """Evaluate the operational profile (`params.operational`, n_events or its `events`)
    and write the report into out_dir (default reports/operational). Returns metrics.
    The learned controllers among `controllers` fly their saved models (`models`: name ->
    model zip, default models/operational/<name>/model.zip)."""
    cfg = params.operational
    learned = learned_controllers(params, controllers, models)
    n = cfg.events if n_events is None else int(n_events)
    if n < 1:
        raise ValueError(f"operational: the number of events must be >= 1, got {n}")
    out = params.path("reports/operational") if out_dir is None else Path(out_dir)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    remove_stale(out)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="evaluate_operational", unit="ev")
    t0 = time.perf_counter()
    try:
        records = evaluate(cfg, n, tuple(controllers), keep_dv=True, progress=bar,
                           learned=learned)
    finally:
        if bar is not None:
            bar.close()
    t_eval = time.perf_counter() - t0
    m = metrics(records, cfg, cfg.seed)
    samples = sample_events(records, cfg, min(params.report.sample_episodes, n))
    samples_ev = S.generate(cfg, np.array(samples))
    info = {"profile": PROFILE, "events": n, "seed": cfg.seed, "thruster": cfg.thruster,
            "controllers": list(order_controllers(records)), "sample_events": samples}
    if tuple(cfg.n_threats) != (1, 1):  # (the one-threat report keeps its historical info)
        info["n_threats"] = list(cfg.n_threats)
    remove_path(tmp)
    tmp.mkdir(parents=True)
    try:
        write_outputs(tmp, params, records, m, info, samples_ev)
        fix_modes(tmp)
        replace_path(tmp, out)
    except BaseException:
        remove_path(tmp)
        raise
    dt = time.perf_counter() - t0
    print(metrics_table(m, cfg, n).to_markdown())
    print(json.dumps({"events": n, "evaluate_s": round(t_eval, 1), "total_s": round(dt, 1),
                      "out": str(out)}))
    return m
