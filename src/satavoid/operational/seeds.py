"""The operational learned controllers over several training seeds (`satavoid
operational-seeds`, docs/operational.md "Learned controllers").

Each (algorithm, seed) is trained by `operational.train.train` into
<work>/models/<algo>-seed<s>/ (a finished run with the same params hash is kept: an
interrupted study resumes), then every model, the rule, no-action and the oracle fly the
same `operational.events` evaluation events (`operational.seed`) in one pass. Per model the
operational metrics (`evaluate.metrics`) go to <work>/metrics.json; the summary, into
<out> (default reports/operational-seeds/): summary.json, table.md, per algorithm and metric
the mean, the worst seed, the IQM (rliable) with 95 % stratified-bootstrap intervals over
the seeds, the rule's value, and per seed the issue-18 check: lower residual risk than the
rule (mean pc_final and missed events) at no more delta-v, with fewer unnecessary
manoeuvres.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from satavoid.fileio import atomic_write_json, atomic_write_text
from satavoid.operational.criteria import beats_rule, flat_metrics

# (key, label, lower is better)
METRICS = (
    ("pc_final_mean", "mean pc_final", True),
    ("missed_rate", "missed events (pc_final > 1e-4)", True),
    ("unnecessary_rate", "unnecessary manoeuvres", True),
    ("manoeuvre_rate", "manoeuvring events", True),
    ("dv_cmps_mean", "delta-v (cm/s / event)", True),
    ("dv_ratio_to_rule", "delta-v / rule", True),
    ("dv_ratio_to_oracle", "delta-v / oracle", True),
    ("collisions", "collisions", True),
)
BOOTSTRAP_REPS = 5000
BOOTSTRAP_SEED = 20261220


def _one_numba_thread() -> None:
    """Worker initializer: one numba thread per training process (the burn solver's
    parallel kernel would otherwise start a thread per core in each of the `jobs`
    processes; the results do not depend on the thread count)."""
    import numba

    numba.set_num_threads(1)


def _train_one(job: tuple) -> dict:
    from satavoid.config import resolve_params
    from satavoid.operational.train import train

    params_path, algo, seed, out = job
    params = resolve_params(params_path)
    done = Path(out) / "train.json"
    if done.is_file():
        rec = json.loads(done.read_text())
        if rec.get("params_hash") == params.hash() and rec.get("seed") == seed:
            return {**rec, "skipped": True}
    return train(params, algo, out, seed=seed, log_mlflow=False, progress=False)


def _train_pool(jobs_list: list[tuple], jobs: int) -> list[dict]:
    """`_train_one` over `jobs_list`, `jobs` processes at once. Interrupted (Ctrl-C, or a
    SIGTERM to this process alone, which the workers do not see), the workers are stopped
    rather than waited for: their trainings write into temporary folders that the next run
    removes, and a finished seed's folder is reused. Only this pool's workers are stopped:
    other children of the calling process (another pool, a server) are left alone."""
    from satavoid.tracking import sigterm_raises

    ex = ProcessPoolExecutor(jobs, mp_context=get_context("spawn"),
                             initializer=_one_numba_thread)
    try:
        with sigterm_raises():
            out = list(ex.map(_train_one, jobs_list))
    except BaseException:
        # the executor's own processes (its `_processes`, the one handle CPython gives
        # before 3.14's terminate_workers), taken before shutdown() drops them
        workers = list((getattr(ex, "_processes", None) or {}).values())
        ex.shutdown(wait=False, cancel_futures=True)
        for p in workers:
            if p.is_alive():
                p.terminate()
        for p in workers:
            p.join(10)
        raise
    ex.shutdown()
    return out


def summarize(per: dict, rule: dict, algos, seeds) -> dict:
    from satavoid.sweep.stats import seed_stats

    # a generator per row (the seed and the number of seeds): a row's interval does not
    # depend on the other metrics or algorithms of the study
    out = {"rule_based": rule, "algorithms": {}}
    for a in algos:
        rows = {s: per[f"{a}-seed{s}"] for s in seeds}
        stats = {}
        for key, _, lower in METRICS:
            x = np.array([rows[s][key] for s in seeds], float)
            st = seed_stats(x, seeds, lower, BOOTSTRAP_REPS, BOOTSTRAP_SEED)
            stats[key] = {"mean": st["mean"], "mean_ci95": [st["mean_lo"], st["mean_hi"]],
                          "iqm": st["iqm"], "iqm_ci95": [st["iqm_lo"], st["iqm_hi"]],
                          "worst": st["worst"], "worst_seed": st["worst_seed"],
                          "rule": rule.get(key)}
        checks = {str(s): beats_rule(rows[s], rule) for s in seeds}
        out["algorithms"][a] = {"seeds": {str(s): rows[s] for s in seeds}, "stats": stats,
                                "checks": checks,
                                "pass_all_seeds": all(c["pass"] for c in checks.values())}
    return out


def _g(v, f="{:.3g}"):
    return "-" if v is None else f.format(v)


def markdown(summary: dict, info: dict) -> str:
    lines = [f"# Learned operational controllers over {len(info['seeds'])} training seeds",
             "", f"{info['events']:,} evaluation events (operational.seed {info['seed']}), "
             f"seeds {', '.join(map(str, info['seeds']))}. Intervals: 95 % bootstrap over the "
             "seeds (mean, IQM).", ""]
    if "training_env" in info:
        env = info["training_env"]
        lines += ["Training recipe (operational.env): " + ", ".join(
            f"{k} {env[k]}" for k in ("history_features", "w_unnecessary", "late_start_fraction",
                                       "late_start_cdms", "w_dv_per_cmps", "w_missed",
                                       "w_risk")) + f"; train_nominal_miss_sigma_max "
                  f"{info['train_nominal_miss_sigma_max']}.", ""]
    for a, d in summary["algorithms"].items():
        lines += [f"## {a}", ""]
        lc = info.get("last_chance_log10", {}).get(a)
        if lc is not None:
            lines += [f"Last chance (`operational.learned.{a}.last_chance_log10`): a wait at "
                      f"the final CDM above pc_threshold is a burn to 1e{lc:g}.", ""]
        cost = info.get("last_chance_cost", {}).get(a)
        if cost is not None:
            unit = "unit" if cost == 1 else "units"
            how = info.get("probe", f"`operational.learned.{a}.last_chance_cost`")
            lines += [f"Trained with a cost of {cost:g} reward {unit} on every burn the last "
                      f"chance forced (training env only; {how}).", ""]
        lines += ["| metric | rule | mean [95 % CI] | IQM [95 % CI] | worst "
                  "(seed) |", "| --- | --- | --- | --- | --- |"]
        for key, label, _ in METRICS:
            s = d["stats"][key]
            lines.append(f"| {label} | {_g(s['rule'])} | {_g(s['mean'])} [{_g(s['mean_ci95'][0])}"
                         f", {_g(s['mean_ci95'][1])}] | {_g(s['iqm'])} [{_g(s['iqm_ci95'][0])}, "
                         f"{_g(s['iqm_ci95'][1])}] | {_g(s['worst'])} ({s['worst_seed']}) |")
        lines += ["", "| seed | mean pc_final | missed | unnecessary | delta-v / rule | lower "
                  "risk | no more delta-v | fewer unnecessary | pass |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for s, x in d["seeds"].items():
            c = d["checks"][s]
            lines.append(f"| {s} | {_g(x['pc_final_mean'])} | {100 * x['missed_rate']:.2f} % | "
                         f"{100 * x['unnecessary_rate']:.2f} % | {x['dv_ratio_to_rule']:.3f} | "
                         f"{c['lower_risk']} | {c['no_more_dv']} | {c['fewer_unnecessary']} | "
                         f"**{c['pass']}** |")
        lines += ["", f"All seeds pass: **{d['pass_all_seeds']}**", ""]
    return "\n".join(lines) + "\n"


class StudyOutError(ValueError):
    """--out holds a study of other params."""


def check_out(out: Path, params_hash: str, info_extra: dict | None = None) -> None:
    """A study in `out` of other params is not overwritten: StudyOutError naming both hashes
    (the committed studies in reports/ each record the params they ran on). Nor is one of
    the same params but another training recipe: a probe's (info_extra, with its "probe"
    key; docs/probes/) differs from the pipeline's and from another probe's."""
    f = out / "summary.json"
    if not f.is_file():
        return
    try:
        info = json.loads(f.read_text())["info"]
        old = info["params_hash"]
    except (ValueError, KeyError, TypeError):
        info, old = {}, None
    if old != params_hash:
        raise StudyOutError(f"operational-seeds: {f} holds a study of other params (params hash "
                         f"{old}; this run {params_hash}): pass another --out, or --overwrite")
    extra = info_extra or {}
    keys = sorted(set(extra) | ({"probe"} & set(info)))
    diff = [f"{k}: {info.get(k)!r} there, {extra.get(k)!r} in this run" for k in keys
            if info.get(k) != extra.get(k)]
    if diff:
        raise StudyOutError(f"operational-seeds: {f} holds a study of the same params trained "
                            f"otherwise ({'; '.join(diff)}): pass another --out, or "
                            "--overwrite")


def run(params, params_path, seeds, algos, events=None, work=None, out=None, jobs=1,
        progress=True, overwrite=False, info_extra=None) -> dict:
    """Train (or keep) every (algorithm, seed), evaluate them, write the study to `out`.
    info_extra: more of the study's info (a probe's own training recipe, docs/probes/); its
    "last_chance_cost" ({algo: reward units}) is named in the table."""
    from satavoid.operational import evaluate as E
    from satavoid.operational.train import load_policy, policy_burns

    cfg = params.operational
    n = cfg.events if events is None else int(events)
    work = Path(work) if work else params.path(".cache/operational-seeds")
    out = Path(out) if out else params.path("reports/operational-seeds")
    if not overwrite:
        check_out(out, params.hash(), info_extra)  # before hours of training
    jobs_list = [(params_path, a, int(s), str(work / "models" / f"{a}-seed{s}"))
                 for a in algos for s in seeds]
    if jobs > 1:
        trained = _train_pool(jobs_list, jobs)
    else:
        trained = [_train_one(j) for j in jobs_list]
    learned = {}
    for (_, a, s, path), rec in zip(jobs_list, trained):
        print(json.dumps({"trained": f"{a}-seed{s}", **rec}))
        m = load_policy(Path(path) / "model.zip", params, a)
        learned[f"{a}-seed{s}"] = (lambda mm, aa: (lambda ev: policy_burns(mm, aa, params,
                                                                            ev)))(m, a)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="operational-seeds eval", unit="ev")
    try:
        names = ("no_action", "rule_based", "optimal", *learned)
        rec = E.evaluate(cfg, n, names, progress=bar, learned=learned)
    finally:
        if bar is not None:
            bar.close()
    m = E.metrics(rec, cfg, cfg.seed)
    atomic_write_json(work / "metrics.json", m)
    rule = flat_metrics(m["rule_based"], m["rule_based"])
    per = {k: flat_metrics(m[k], m["rule_based"]) for k in learned}
    summary = summarize(per, rule, algos, [int(s) for s in seeds])
    info = {"events": n, "seed": cfg.seed, "seeds": [int(s) for s in seeds],
            "algorithms": list(algos), "params_hash": params.hash(),
            "timesteps": {a: getattr(cfg.learned, a).total_timesteps for a in algos},
            # the training recipe (reward, observation, replay): a study is readable
            # without the params file it ran from
            "training_env": cfg.env.model_dump(mode="json"),
            "train_nominal_miss_sigma_max": cfg.learned.train_nominal_miss_sigma_max,
            "last_chance_log10": {a: getattr(cfg.learned, a).last_chance_log10
                                  for a in algos}}
    cost = {a: getattr(cfg.learned, a).last_chance_cost for a in algos
            if getattr(cfg.learned, a).last_chance_cost is not None}
    if cost:  # the knob's (a study without it records none, as before the knob)
        info["last_chance_cost"] = cost
    info.update(info_extra or {})
    write(out, info, summary)
    return summary


def write(out: Path, info: dict, summary: dict) -> None:
    atomic_write_json(out / "summary.json", {"info": info, **summary})
    atomic_write_text(out / "table.md", markdown(summary, info))
    print(markdown(summary, info))


def resummarize(out: Path) -> dict:
    """Recompute a study's statistics, checks and table from the per-seed rows its
    summary.json holds (no training, no evaluation); rewrites summary.json and table.md."""
    f = Path(out) / "summary.json"
    if not f.is_file():
        raise StudyOutError(f"operational-seeds: no study in {out} (no summary.json)")
    d = json.loads(f.read_text())
    info = d["info"]
    seeds = [int(s) for s in info["seeds"]]
    algos = list(info.get("algorithms") or d["algorithms"])  # the study's order
    per = {f"{a}-seed{s}": d["algorithms"][a]["seeds"][str(s)] for a in algos for s in seeds}
    summary = summarize(per, d["rule_based"], algos, seeds)
    write(Path(out), info, summary)
    return summary


def cli_run(args: argparse.Namespace) -> int:
    from satavoid.config import resolve_params

    if args.summary_only:
        out = Path(args.out) if args.out else resolve_params(args.params).path(
            "reports/operational-seeds")
        try:
            resummarize(out)
        except StudyOutError as err:
            print(err, file=sys.stderr)
            return 2
        return 0
    params = resolve_params(args.params)
    seeds = ([int(x) for x in args.seeds.split(",") if x] if args.seeds
             else list(params.operational.learned.seeds))
    algos = [x for x in args.algos.split(",") if x]
    bad = [a for a in algos if a not in ("ppo", "dqn")]
    if bad or not algos or not seeds:
        raise SystemExit(f"operational-seeds: --algos takes ppo,dqn (got {args.algos!r}) and "
                         "at least one seed")
    try:
        run(params, args.params, seeds, algos, args.events, args.work, args.out, args.jobs,
            overwrite=args.overwrite)
    except StudyOutError as err:
        print(err, file=sys.stderr)
        return 2
    return 0
