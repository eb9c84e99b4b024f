"""Evaluation of the operational profile: nonlinear outcome check, metrics, tables.

Per event the threat's true trajectory is propagated once (`scenario.generate`) and reused
by every controller. A controller's burns are flown by the core (`dynamics.advance`, RK4,
J2, Sun, Moon) from the agent's true state at the CDM times, each burn as a held
acceleration dv / (n dt) over n = ceil(|dv| / (F / m) / dt) >= 1 integration steps
starting at its CDM time (chemical: one 60 s step, a 10 cm/s burn needs 30 s at 3.3 mm/s^2,
so it is effectively impulsive; electric: 5.5e-5 m/s^2, 1 cm/s in 3 min). Per event and
controller: the true closest approach over TCA +- collision_window (cubic Hermite between
steps, `dynamics.segment_min_distance`), collision if < hbr for any threat; `pc_final`,
the combined Pc 1 - prod(1 - Pc_i) of the flown trajectory on the final CDMs (each threat's
mean miss shifted by the flown change of the agent's TCA position, nonlinear, with the flown
relative velocity, its covariance); manoeuvre count,
first lead time, delta-v, fuel; the box check at the end of the episode: the longitude /
latitude offset from the unmanoeuvred trajectory (the station-keeping plan keeps that one
at the box centre) against +- box_half_width_deg.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy import stats

from satavoid.astro import constants as AC
from satavoid.astro import dynamics as D
from satavoid.astro.ephemeris import ephemeris_table
from satavoid.fileio import atomic_write_json, atomic_write_text
from satavoid.operational import scenario as S
from satavoid.operational.controllers import CONTROLLERS, CdmSeries
from satavoid.risk.pc import pc_foster
from satavoid.risk.pc3d import binomial_interval

CLASSICAL = ("no_action", "rule_based", "rule_final_cdm", "impulsive", "optimal")
RECORD_FIELDS = ("event", "collision", "miss_true_m", "pc_final", "pc_final_no_action",
                 "manoeuvres", "lead_time_h", "dv_mps", "fuel_kg", "box_violation",
                 "dlon_deg", "dlat_deg", "speed_mps", "pc_first", "n_threats")


def fly(ev, dv, cfg, fm=None):
    """Fly burns dv (n, K, 3) (at the CDM times) for all events of `ev` with the core.

    Returns dict: miss_true_m (n,) (the closest of the active threats), miss_threat_m
    (n, M) (inf: inactive slot), r_tca, v_tca (n, 3) (agent at TCA), r_end, v_end,
    fuel_kg (n,)."""
    tl = ev.tl
    fm = D.force_model() if fm is None else fm
    table = ephemeris_table(cfg.epoch_utc, tl.t_end_s + tl.dt_s, S.EPHEMERIS_GRID_S)
    n, K = dv.shape[:2]
    thr = cfg.thrusters[cfg.thruster]
    mag = np.linalg.norm(dv, axis=-1)  # (n, K)
    has = mag > 0
    k0 = int(np.argmax(has.any(axis=0))) if has.any() else K - 1
    step_k = np.array([tl.step(t) for t in tl.t_cdm_s])
    # finite burns: mass after each burn (rocket equation), duration, held acceleration
    ve = thr.isp_s * AC.G0_MPS2
    mass = np.full(n, cfg.mass_kg)
    nsteps = np.zeros((n, K), np.int64)
    for k in range(K):
        a_max = thr.thrust_n / mass
        nsteps[:, k] = np.where(has[:, k], np.ceil(mag[:, k] / a_max / tl.dt_s - 1e-12), 0)
        nsteps[:, k] = np.where(has[:, k], np.maximum(nsteps[:, k], 1), 0)
        mass = mass * np.exp(-mag[:, k] / ve)
    fuel = cfg.mass_kg - mass
    acc_k = np.where(has[..., None], dv / np.maximum(nsteps, 1)[..., None] / tl.dt_s, 0.0)
    # copies: ascontiguousarray of an already contiguous slice is a view, and the flight
    # below advances r, v in place (it overwrote the events' CDM states)
    r = np.array(ev.agent_r_cdm[:, k0], dtype=float, order="C", copy=True)
    v = np.array(ev.agent_v_cdm[:, k0], dtype=float, order="C", copy=True)
    owner = np.zeros(n, np.int64)
    tables = np.ascontiguousarray(table[None])
    t = np.array([tl.t_cdm_s[k0]])
    zero = np.zeros((n, 3))
    n_tca, n_end, nw = tl.step(tl.t_tca_s), tl.step(tl.t_end_s), tl.step(tl.window_s)
    w0 = n_tca - nw
    burn_end = step_k + nsteps.max(axis=0)
    dmin = np.full((n, ev.n_slots), np.inf)
    out = {}
    prev = None
    for j in range(step_k[k0], n_end + 1):
        if w0 <= j <= n_tca + nw:
            i = j - w0
            p = ev.threat_r_win[i] - r[:, None]
            w = ev.threat_v_win[i] - v[:, None]
            if prev is not None:
                d, _ = D.segment_min_distance(prev[0], prev[1], p, w, tl.dt_s)
                dmin = np.minimum(dmin, d)
            prev = (p, w)
        if j == n_tca:
            out["r_tca"], out["v_tca"] = r.copy(), v.copy()
        if j == n_end:
            break
        act = (j >= step_k) & (j < burn_end)
        if act.any():
            on = (j >= step_k[None]) & (j < step_k[None] + nsteps)
            acc = np.ascontiguousarray(np.einsum("nk,nki->ni", on, acc_k))
        else:
            acc = zero
        D.advance(r, v, owner, t, acc, tl.dt_s, tables, S.EPHEMERIS_GRID_S, fm, D.RK4)
        t[0] += tl.dt_s
    dmin = np.where(ev.active, dmin, np.inf)
    out.update(miss_true_m=dmin.min(axis=1), miss_threat_m=dmin, r_end=r, v_end=v,
               fuel_kg=fuel)
    return out


def _lonlat_deg(r):
    return np.degrees(np.arctan2(r[:, 1], r[:, 0])), np.degrees(
        np.arcsin(r[:, 2] / np.linalg.norm(r, axis=-1)))


def no_burn_flight(ev, cfg, fm=None) -> dict:
    """`fly` of the chunk `ev` without any burn: every controller's reference flight."""
    n, K = ev.pc.shape
    return fly(ev, np.zeros((n, K, 3)), cfg, fm)


def evaluate_chunk(ev, cfg, controllers=CLASSICAL, fm=None, learned=None,
                   base=None) -> dict[str, dict]:
    """Per-event records {controller: {field: (n,) array}} of one generated chunk.
    learned: {name: fn(ev) -> ECI burns (n, K, 3)} for controllers that are not
    `CONTROLLERS` (the learned ones, `operational.train.policy_burns`). base: the chunk's
    `no_burn_flight`, if already flown (checkpoint validation flies the same events again
    and again)."""
    series = CdmSeries.from_events(ev, cfg.hbr_m)
    n, K = ev.pc.shape
    base = no_burn_flight(ev, cfg, fm) if base is None else base
    lon0, lat0 = _lonlat_deg(base["r_end"])
    f = K - 1
    top_speed = ev.speed_mps[np.arange(n), top_threat(ev)]
    res = {}
    learned = learned or {}
    for name in controllers:
        dv = learned[name](ev) if name in learned else CONTROLLERS[name](series, cfg)
        mag = np.linalg.norm(dv, axis=-1)
        man = (mag > 0).any(axis=1)
        rows = np.flatnonzero(man)
        flown = {k: np.array(v, copy=True) for k, v in base.items()}
        if len(rows):
            sub = _subset(ev, rows)
            o = fly(sub, dv[rows], cfg, fm)
            for k in flown:
                flown[k][rows] = o[k]
        shift = flown["r_tca"] - base["r_tca"]
        pcf = flown_pc_final(ev, shift, flown["v_tca"], cfg.hbr_m)
        lon, lat = _lonlat_deg(flown["r_end"])
        dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
        dlat = lat - lat0
        first = np.argmax(mag > 0, axis=1)
        lead = np.where(man, (ev.tl.t_tca_s - ev.tl.t_cdm_s[first]) / 3600.0, np.nan)
        res[name] = dict(
            event=ev.index, collision=flown["miss_true_m"] < cfg.hbr_m,
            miss_true_m=flown["miss_true_m"], pc_final=pcf, pc_final_no_action=ev.pc[:, f],
            manoeuvres=(mag > 0).sum(axis=1), lead_time_h=lead, dv_mps=mag.sum(axis=1),
            fuel_kg=flown["fuel_kg"], box_violation=(np.abs(dlon) > cfg.box_half_width_deg)
            | (np.abs(dlat) > cfg.box_half_width_deg), dlon_deg=dlon, dlat_deg=dlat,
            speed_mps=top_speed, pc_first=ev.pc[:, 0], n_threats=ev.n_threats, dv_rows=dv)
    return res


def top_threat(ev) -> np.ndarray:
    """(N,) slot of each event's threat with the highest final-CDM no-action Pc."""
    return np.argmax(ev.pc_threat[:, :, -1], axis=1)


def flown_pc_final(ev, shift_m, v_tca_mps, hbr_m) -> np.ndarray:
    """Combined final-CDM Pc (N,) of the flown trajectories: every threat's final mean miss
    shifted by the agent's flown TCA position change shift_m (N, 3), the flown relative
    velocity (agent velocity v_tca_mps (N, 3) at TCA), the threat's final covariance."""
    n, m = ev.active.shape
    f = ev.tl.n_cdm - 1
    r = ev.r_rel[:, :, f] - shift_m[:, None]
    v = ev.threat_v_tca - v_tca_mps[:, None]
    pc = pc_foster(r.reshape(-1, 3), v.reshape(-1, 3), ev.cov[:, :, f].reshape(-1, 3, 3),
                   hbr_m).reshape(n, m)
    return S.combined_pc(np.where(ev.active, pc, 0.0), axis=1)


def _subset(ev, rows):
    import dataclasses

    kw = {}
    for fld in dataclasses.fields(ev):
        x = getattr(ev, fld.name)
        if fld.name in ("threat_r_win", "threat_v_win"):
            kw[fld.name] = x[:, rows]
        elif isinstance(x, np.ndarray):
            kw[fld.name] = x[rows]
        else:
            kw[fld.name] = x
    return type(ev)(**kw)


def chunks(cfg, n_events: int | None = None, fm=None):
    """The generated events 0 .. n_events - 1 (default cfg.events), cfg.chunk_events at a
    time (a generator: one chunk in memory at a time)."""
    n_events = cfg.events if n_events is None else int(n_events)
    for i0 in range(0, n_events, cfg.chunk_events):
        yield S.generate(cfg, np.arange(i0, min(n_events, i0 + cfg.chunk_events)), fm)


def evaluate(cfg, n_events: int | None = None, controllers=CLASSICAL, fm=None, *,
             keep_dv: bool = False, progress=None, learned=None, events=None, bases=None):
    """Records {controller: {field: (N,) array}} over events 0 .. n_events - 1.

    keep_dv: also keep each controller's burns per CDM time as field "dv_cdm_mps"
    (N, K, 3) (the decision-time figure and the sample events need them). progress: an
    object with update(n) (e.g. tqdm), told the number of events of each finished chunk.
    learned: as `evaluate_chunk`. events: already generated chunks to fly instead of
    `chunks(cfg, n_events, fm)` (checkpoint validation keeps its events in memory), and
    bases: their `no_burn_flight`s, in the same order (None: flown here)."""
    if events is not None and n_events is not None:
        raise ValueError("evaluate: give n_events or events, not both")
    if bases is not None and (events is None or len(bases) != len(events)):
        raise ValueError("evaluate: bases go with events, one per chunk")
    acc: dict[str, dict[str, list]] = {c: {} for c in controllers}
    evs = chunks(cfg, n_events, fm) if events is None else events
    for i, ev in enumerate(evs):
        base = None if bases is None else bases[i]
        for c, rec in evaluate_chunk(ev, cfg, controllers, fm, learned, base).items():
            for k, v in rec.items():
                if k == "dv_rows":
                    if keep_dv:
                        acc[c].setdefault("dv_cdm_mps", []).append(v)
                else:
                    acc[c].setdefault(k, []).append(v)
        if progress is not None:
            progress.update(ev.n)
    return {c: {k: np.concatenate(v) for k, v in d.items()} for c, d in acc.items()}


# --------------------------------------------------------------------------- metrics
def _rate(mask):
    k, n = int(np.sum(mask)), int(np.size(mask))
    lo, hi = binomial_interval(k, n) if n else (np.nan, np.nan)
    return {"count": k, "n": n, "rate": k / n if n else None, "ci95": [float(lo), float(hi)]}


def _mean(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"mean": None, "ci95": [None, None], "n": 0}
    m = float(np.mean(x))
    if len(x) < 2:
        return {"mean": m, "ci95": [m, m], "n": 1}
    h = float(stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / np.sqrt(len(x)))
    lo = m - h
    if (x >= 0).all():  # a non-negative quantity (Pc, delta-v, lead time): no negative bound
        lo = max(lo, 0.0)
    return {"mean": m, "ci95": [lo, m + h], "n": int(len(x))}


def metrics(records, cfg, seed: int = 0) -> dict:
    """Operational metrics per controller with 95 % intervals (Wilson for rates, Student t
    for means, a seeded bootstrap over events for the delta-v ratio to the oracle). The
    bootstrap is paired: one set of event resamples, drawn from `seed` alone, serves every
    controller, so a controller's interval does not depend on which others are evaluated
    or in what order."""
    out = {}
    oracle = records.get("optimal")
    idx = None
    if oracle is not None and oracle["dv_mps"].sum() > 0:
        n = len(oracle["dv_mps"])
        idx = np.random.default_rng(seed).integers(0, n, (cfg.bootstrap_resamples, n))
    for c, r in records.items():
        man = r["manoeuvres"] > 0
        m = {
            "events": int(len(r["event"])),
            "collisions": _rate(r["collision"]),
            "pc_final_mean": _mean(r["pc_final"]),
            "pc_final_max": float(np.max(r["pc_final"])),
            "missed_events": _rate(r["pc_final"] > cfg.pc_threshold),
            "unnecessary_manoeuvres": _rate(man & (r["pc_final_no_action"] < cfg.pc_threshold)),
            "manoeuvre_rate": _rate(man),
            "manoeuvre_count": _mean(r["manoeuvres"]),
            "lead_time_h": _mean(r["lead_time_h"][man]),
            "dv_cmps": _mean(r["dv_mps"] * 100.0),
            "dv_cmps_per_manoeuvring_event": _mean(r["dv_mps"][man] * 100.0),
            "box_violations": _rate(r["box_violation"]),
        }
        if idx is not None:
            a, b = r["dv_mps"], oracle["dv_mps"]
            if len(a) != len(b):
                raise ValueError(f"controller {c!r} has {len(a)} events, the oracle "
                                 f"{len(b)}: the delta-v ratio pairs them event by event")
            boots = a[idx].sum(1) / np.maximum(b[idx].sum(1), 1e-300)
            m["dv_ratio_to_oracle"] = {"ratio": float(a.sum() / b.sum()),
                                       "ci95": [float(np.percentile(boots, 2.5)),
                                                float(np.percentile(boots, 97.5))]}
        out[c] = m
    return out


def _fmt_rate(x):
    return f"{100 * x['rate']:.2f} % [{100 * x['ci95'][0]:.2f}, {100 * x['ci95'][1]:.2f}]"


def _fmt_mean(x, f="{:.3g}"):
    if x["mean"] is None:
        return "-"
    return f"{f.format(x['mean'])} [{f.format(x['ci95'][0])}, {f.format(x['ci95'][1])}]"


def markdown_table(m: dict) -> str:
    cols = ["controller", "collisions", "mean pc_final", "max pc_final", "missed (pc_final > "
            "1e-4)", "unnecessary manoeuvres", "manoeuvres / event", "lead time (h)",
            "delta-v (cm/s / event)", "delta-v / oracle", "box violations"]
    lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for c, x in m.items():
        ratio = x.get("dv_ratio_to_oracle")
        rs = "-" if ratio is None else (f"{ratio['ratio']:.3g} [{ratio['ci95'][0]:.3g}, "
                                        f"{ratio['ci95'][1]:.3g}]")
        lines.append("| " + " | ".join([
            c, _fmt_rate(x["collisions"]), _fmt_mean(x["pc_final_mean"]),
            f"{x['pc_final_max']:.3g}", _fmt_rate(x["missed_events"]),
            _fmt_rate(x["unnecessary_manoeuvres"]), _fmt_mean(x["manoeuvre_count"]),
            _fmt_mean(x["lead_time_h"], "{:.1f}"), _fmt_mean(x["dv_cmps"]), rs,
            _fmt_rate(x["box_violations"])]) + " |")
    return "\n".join(lines) + "\n"


def write_report(m: dict, out_dir, info: dict) -> tuple[Path, Path]:
    out = Path(out_dir)
    j = atomic_write_json(out / "metrics.json", {"info": info, "controllers": m})
    md = (f"# Operational profile: {info['events']} events\n\n" + markdown_table(m)
          + "\n95 % intervals: Wilson (rates), Student t (means), bootstrap (ratio).\n")
    t = atomic_write_text(out / "table.md", md)
    return j, t


# --------------------------------------------------------------------------- CLI
def cli_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", default=None, help="output folder (default: "
                    "reports/operational of the project)")
    ap.add_argument("--events", type=int, default=None, help="events (default: "
                    "operational.events)")
    ap.add_argument("--controllers", default=None, metavar="A,B", help="default: the "
                    "classical ones and operational.learned.controllers")
    ap.add_argument("--models", default=None, metavar="ppo=PATH,dqn=PATH", help="model zips "
                    "of the learned controllers (default: models/operational/<c>/model.zip)")


def cli_run(args: argparse.Namespace) -> int:
    """`satavoid operational-eval`: the whole operational report (`report.run_stage`)."""
    from satavoid.config import resolve_params
    from satavoid.operational.report import run_stage

    params = resolve_params(args.params)
    learned = params.operational.learned.controllers
    if args.controllers is None:
        names = CLASSICAL + tuple(learned)
    else:
        names = tuple(x for x in args.controllers.split(",") if x)
    valid = sorted(CONTROLLERS) + ["dqn", "ppo"]
    unknown = [x for x in names if x not in valid]
    if unknown or not names:
        raise SystemExit(f"operational-eval: unknown controller(s) {unknown or names}; "
                         f"valid: {valid}")
    models = {}
    for spec in (args.models or "").split(","):
        if spec:
            name, _, path = spec.partition("=")
            if name not in ("ppo", "dqn") or not path:
                raise SystemExit(f"operational-eval: --models takes ppo=PATH,dqn=PATH, got "
                                 f"{spec!r}")
            models[name] = path
    run_stage(params, out_dir=args.out, n_events=args.events, controllers=names,
              models=models)
    return 0
