"""`satavoid repro`: `dvc repro` with independent stages running at the same time.

DVC runs a pipeline's stages one after another, and every stage here is one process on
one core (torch and numba pinned for bit-identical results), so on a machine with k cores
a plain `dvc repro` leaves k - 1 of them idle while, say, the operational trainings and the
paper branch wait for each other. DVC supports running `dvc repro` of independent stages
in several processes at once (its repository lock is released while a stage's command
runs and taken again to record the outputs; `dvc --wait-for-lock` makes a process wait
for it instead of failing). This is the scheduler for that:

- the stages of the targets' upstream closure (all stages by default) come from DVC's own
  graph of dvc.yaml (`dvc.repo.Repo(...).index.graph`);
- each runs as `dvc --wait-for-lock repro --single-item <stage>` once every stage it
  depends on has finished here, at most `jobs` at a time; DVC itself decides whether the
  stage changed (an unchanged one is skipped in a second or two), runs it and writes its
  dvc.lock entry, exactly as under `dvc repro`;
- the order of start is planned on estimates, in minutes, from each stage's
  `meta: {minutes: N}` in dvc.yaml (1 where missing): the start order of the shortest
  schedule on them (`Dag.plan`: a search over which ready stages fill the free cores,
  from critical path first, the longest estimated path to the end of the DAG). On this
  repository's DAG critical path first would start both operational trainings at once
  and leave the paper branch's serial chain for last; the plan starts the paper chain
  beside the longer training. The plan changes only when stages run, never what they
  compute;
- each stage's output goes to `<log_dir>/<stage>.log` (other characters than letters,
  digits, `.`, `@`, `-` of a stage's address as `_`) (two stages' progress bars on one
  terminal would interleave); a line per start and end is printed, and at the end a table
  of the stages' wall times;
- if a stage fails, no new stage starts, the running ones finish (their work is recorded,
  nothing is lost), the failed stage's log tail is printed and the exit status is 1;
  Ctrl-C reaches the running stages (DVC keeps what was recorded), exit status 130;
- at the end `dvc status` must be clean for the targets: a stage that should have run
  and did not is an error, never a silent stale result.

The numba burn solver's thread pool gets cores // jobs threads per stage (its results do
not depend on the thread count); everything else a stage computes is single-threaded
already. `jobs=1` is `dvc repro` stage by stage.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import re
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

DEFAULT_MINUTES = 1.0
PLAN_MAX_STAGES = 16  # exhaustive start-order search up to this many stages
PLAN_MAX_NODES = 200_000  # ... and this many search nodes (then the best found)


class ReproError(RuntimeError):
    """A DAG the scheduler cannot run (a target that is no stage, a meta.minutes that is
    no positive number), or a pipeline not up to date after the run."""


@dataclasses.dataclass(frozen=True)
class Dag:
    """Stages in dvc.yaml order, upstream[s] = the stages s depends on, minutes[s] = the
    estimate used for the order of start."""

    order: tuple[str, ...]
    upstream: dict[str, frozenset[str]]
    minutes: dict[str, float]

    def closure(self, targets: Sequence[str] = ()) -> Dag:
        """The sub-DAG of targets and everything upstream of them (all stages if none)."""
        if not targets:
            return self
        unknown = [t for t in targets if t not in self.upstream]
        if unknown:
            raise ReproError(f"not a stage of dvc.yaml: {', '.join(unknown)} (stages: "
                             f"{', '.join(self.order)})")
        keep: set[str] = set()
        todo = list(targets)
        while todo:
            s = todo.pop()
            if s not in keep:
                keep.add(s)
                todo.extend(self.upstream[s])
        return Dag(tuple(s for s in self.order if s in keep),
                   {s: self.upstream[s] for s in self.order if s in keep},
                   {s: self.minutes[s] for s in self.order if s in keep})

    def priority(self) -> dict[str, float]:
        """Minutes of the longest path from each stage (itself included) to a sink."""
        down: dict[str, list[str]] = {s: [] for s in self.order}
        for s, ups in self.upstream.items():
            for u in ups:
                down[u].append(s)
        memo: dict[str, float] = {}

        def longest(s: str) -> float:
            if s not in memo:
                memo[s] = self.minutes[s] + max((longest(d) for d in down[s]), default=0.0)
            return memo[s]

        return {s: longest(s) for s in self.order}

    def makespan(self, jobs: int, order: Sequence[str]) -> float:
        """Minutes of the list schedule that starts the ready stages in `order`'s order
        (at most `jobs` at once, every stage taking its estimate)."""
        rank = {s: i for i, s in enumerate(order)}
        t, fin, run = 0.0, set(), {}
        pend = sorted(self.order, key=rank.__getitem__)
        while pend or run:
            for s in [s for s in pend if self.upstream[s] <= fin][:jobs - len(run)]:
                pend.remove(s)
                run[s] = t + self.minutes[s]
            t = min(run.values())
            for s in [s for s, end in run.items() if end <= t]:
                fin.add(s)
                del run[s]
        return t

    def plan(self, jobs: int) -> tuple[str, ...]:
        """The start order of the shortest schedule on the estimates: an exhaustive search
        over which ready stages fill the free slots (branch and bound from the critical-path
        schedule; up to PLAN_MAX_STAGES stages and PLAN_MAX_NODES nodes, else the best found,
        never worse than critical path first). The scheduler uses it as its priority list, so a
        stage that takes longer or shorter than its estimate only shifts the others."""
        prio = self.priority()
        cp = tuple(sorted(self.order, key=lambda s: -prio[s]))  # stable: dvc.yaml order
        if jobs == 1 or len(self.order) > PLAN_MAX_STAGES:
            return cp
        cp_rank = {s: i for i, s in enumerate(cp)}
        best: list = [self.makespan(jobs, cp), cp]
        nodes = [0]

        def dfs(t: float, fin: frozenset, run: dict, seq: tuple) -> None:
            nodes[0] += 1
            if nodes[0] > PLAN_MAX_NODES:  # a wide DAG: keep the best found so far
                return
            pend = [s for s in cp if s not in fin and s not in run]
            bound = max([t + prio[s] for s in pend]
                        + [end + prio[s] - self.minutes[s] for s, end in run.items()] + [t])
            if bound >= best[0] - 1e-9:
                return
            if not pend and not run:
                best[0], best[1] = t, seq
                return
            ready = [s for s in pend if self.upstream[s] <= fin]
            free = jobs - len(run)
            if free > 0 and ready:
                for pick in itertools.combinations(ready, min(free, len(ready))):
                    r = dict(run)
                    for s in pick:
                        r[s] = t + self.minutes[s]
                    dfs(t, fin, r, seq + tuple(sorted(pick, key=cp_rank.__getitem__)))
                return
            t = min(run.values())
            ended = frozenset(s for s, end in run.items() if end <= t)
            dfs(t, fin | ended, {s: e for s, e in run.items() if s not in ended}, seq)

        dfs(0.0, frozenset(), {}, ())
        return best[1]


def _minutes(stage) -> float:
    meta = getattr(stage, "meta", None) or {}
    m = meta.get("minutes", DEFAULT_MINUTES) if isinstance(meta, dict) else DEFAULT_MINUTES
    if isinstance(m, bool) or not isinstance(m, int | float) or not m > 0:
        raise ReproError(f"dvc.yaml stage {stage.addressing}: meta.minutes must be a positive "
                         f"number of minutes (the scheduling estimate), got {m!r}")
    return float(m)


def load_dag(root: str | Path = ".") -> Dag:
    """The DAG of the dvc.yaml under root, from DVC's own index (edges: stage -> the stages
    whose outputs it depends on)."""
    import contextlib

    from dvc.repo import Repo

    # addresses relative to root: a stage of root/dvc.yaml is its name
    with contextlib.chdir(root), Repo(".") as repo:
        stages = list(repo.index.stages)
        graph = repo.index.graph
        names = [s.addressing for s in stages]
        upstream = {s.addressing: frozenset(d.addressing for d in graph.successors(s))
                    for s in stages}
        minutes = {s.addressing: _minutes(s) for s in stages}
    return Dag(tuple(names), upstream, minutes)


@dataclasses.dataclass
class Outcome:
    stage: str
    status: int
    wall_s: float
    ran: bool  # False: DVC found it unchanged and skipped it


def schedule(dag: Dag, jobs: int, start: Callable[[str], object],
             poll: Callable[[object], int | None], *, wait_s: float = 0.5,
             on_event: Callable[[str, str, Outcome | None], None] | None = None,
             clock: Callable[[], float] = time.monotonic,
             sleep: Callable[[float], None] = time.sleep) -> dict[str, Outcome]:
    """Run the stages of `dag`: `start(stage)` launches one and returns a handle, `poll(h)`
    is its exit status or None while it runs. At most `jobs` at once, a stage only after
    all its upstream stages succeeded, the ready stage first that comes first in
    `Dag.plan(jobs)`. After a failure nothing new starts; the running stages
    are waited for. Returns {stage: Outcome} of the stages that ran (`ran` is filled in by
    the caller's on_event, True by default)."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    rank = {s: i for i, s in enumerate(dag.plan(jobs))}
    pending = list(dag.order)
    running: dict[str, tuple[object, float]] = {}
    done: dict[str, Outcome] = {}
    failed = False
    while pending or running:
        if not failed:
            ready = [s for s in pending
                     if all(u in done and done[u].status == 0 for u in dag.upstream[s])]
            ready.sort(key=rank.__getitem__)
            for s in ready[:max(0, jobs - len(running))]:
                pending.remove(s)
                running[s] = (start(s), clock())
                if on_event is not None:
                    on_event("start", s, None)
        finished = [(s, st) for s, (h, _) in running.items() if (st := poll(h)) is not None]
        for s, st in finished:
            _, t0 = running.pop(s)
            done[s] = Outcome(s, int(st), clock() - t0, True)
            failed = failed or st != 0
            if on_event is not None:
                on_event("end", s, done[s])
        if failed and not running:
            break
        if not finished:
            if not running and pending:  # nothing runs, nothing can start: unreachable
                raise ReproError("scheduler stalled with stages pending: "
                                 f"{', '.join(pending)}")
            sleep(wait_s)
    return done


# --------------------------------------------------------------------------- dvc front-end
SKIP_MARK = "didn't change, skipping"


def _tail(path: Path, n: int = 40) -> str:
    try:
        text = path.read_text(errors="replace").replace("\r", "\n")
    except OSError:
        return ""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    return "\n".join(lines[-n:])


def _log_name(stage: str) -> str:
    """A file name for a stage address (sub/dvc.yaml:train@1 -> sub_dvc.yaml_train@1.log)."""
    return re.sub(r"[^\w.@-]", "_", stage) + ".log"


def _child_env(jobs: int) -> dict[str, str]:
    env = dict(os.environ)
    if "NUMBA_NUM_THREADS" not in env:
        env["NUMBA_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // jobs))
    return env


def run(root: str | Path = ".", targets: Sequence[str] = (), jobs: int | None = None, *,
        force: bool = False, no_run_cache: bool = False, log_dir: str | Path | None = None,
        dvc: Sequence[str] = ("dvc",), out=sys.stdout) -> int:
    """Reproduce the DAG under root (the module docstring); returns the exit status."""
    root = Path(root).resolve()
    jobs = int(os.cpu_count() or 1) if jobs is None else int(jobs)
    dag = load_dag(root).closure(tuple(targets))
    logs = Path(log_dir) if log_dir is not None else root / ".cache" / "repro"
    logs = logs if logs.is_absolute() else root / logs
    logs.mkdir(parents=True, exist_ok=True)
    env = _child_env(jobs)
    extra = (["--force"] if force else []) + (["--no-run-cache"] if no_run_cache else [])
    procs: dict[str, subprocess.Popen] = {}
    t_start = time.monotonic()

    def stamp() -> str:
        return time.strftime("%H:%M:%S")

    def start(stage: str) -> subprocess.Popen:
        f = open(logs / _log_name(stage), "wb")  # noqa: SIM115 (closed when the child ends)
        cmd = [*dvc, "--wait-for-lock", "repro", "--single-item", *extra, stage]
        p = subprocess.Popen(cmd, cwd=root, env=env, stdout=f, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL)
        f.close()
        procs[stage] = p
        return p

    def on_event(kind: str, stage: str, o: Outcome | None) -> None:
        if kind == "start":
            print(f"[{stamp()}] start {stage} (estimate {dag.minutes[stage]:g} min)",
                  file=out, flush=True)
            return
        o.ran = SKIP_MARK not in (logs / _log_name(stage)).read_text(errors="replace")
        what = (f"ok: {stage} " + ("ran" if o.ran else "unchanged") if o.status == 0
                else f"FAILED (exit {o.status}): {stage}")
        print(f"[{stamp()}] {what}, {o.wall_s / 60:.1f} min", file=out, flush=True)

    print(f"satavoid repro: {len(dag.order)} stages, {jobs} at a time, logs in {logs}",
          file=out, flush=True)
    try:
        done = schedule(dag, jobs, start, lambda p: p.poll(), on_event=on_event)
    except KeyboardInterrupt:
        # a terminal's Ctrl-C reached the stages too (one process group): let DVC finish
        # its cleanup rather than signal it again
        for p in procs.values():
            p.wait()
        print("satavoid repro: interrupted; what finished is recorded in dvc.lock",
              file=out, flush=True)
        return 130
    wall = time.monotonic() - t_start
    print("\n| stage | status | wall (min) |\n|---|---|---:|", file=out)
    for s in dag.order:
        if s in done:
            o = done[s]
            st = ("ran" if o.ran else "unchanged") if o.status == 0 else f"failed ({o.status})"
            print(f"| {s} | {st} | {o.wall_s / 60:.1f} |", file=out)
        else:
            print(f"| {s} | not started | |", file=out)
    serial = sum(o.wall_s for o in done.values())
    print(f"\nsatavoid repro: {wall / 60:.1f} min wall, {serial / 60:.1f} min of stages "
          f"({serial / max(wall, 1e-9):.2f}x)", file=out, flush=True)
    bad = [o for o in done.values() if o.status != 0]
    if bad:
        for o in bad:
            log = logs / _log_name(o.stage)
            print(f"\n-- {o.stage} failed (exit {o.status}); the end of {log}:\n{_tail(log)}",
                  file=out, flush=True)
        return 1
    st = subprocess.run([*dvc, "status", "--quiet", *dag.order], cwd=root, env=env,
                        capture_output=True, text=True)
    if st.returncode != 0:
        detail = subprocess.run([*dvc, "status", *dag.order], cwd=root, env=env,
                                capture_output=True, text=True).stdout
        print(f"satavoid repro: error: dvc status is not clean after the run:\n{detail}",
              file=out, flush=True)
        return 1
    return 0


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("targets", nargs="*", help="stages to reproduce with everything upstream "
                    "of them (default: every stage of dvc.yaml)")
    ap.add_argument("-j", "--jobs", type=int, default=None,
                    help="stages at a time (default: the number of cores)")
    ap.add_argument("-f", "--force", action="store_true",
                    help="re-run every stage even if unchanged (dvc repro --force)")
    ap.add_argument("--no-run-cache", action="store_true",
                    help="never restore outputs from DVC's run cache (dvc repro --no-run-cache)")
    ap.add_argument("--log-dir", default=None,
                    help="where each stage's output goes (default: .cache/repro)")


def _dvc() -> tuple[str, ...]:
    """The dvc beside this Python (the venv's), else the one on PATH."""
    here = Path(sys.executable).parent / "dvc"
    return (str(here),) if here.is_file() else ("dvc",)


def cli_run(args: argparse.Namespace) -> int:
    if args.jobs is not None and args.jobs < 1:
        print(f"satavoid repro: error: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    try:
        return run(".", args.targets, args.jobs, force=args.force,
                   no_run_cache=args.no_run_cache, log_dir=args.log_dir, dvc=_dvc())
    except ReproError as err:
        print(f"satavoid repro: error: {err}", file=sys.stderr)
        return 2


def _register() -> None:
    from satavoid.cli import Subcommand, register

    register(Subcommand(
        "repro", "dvc repro with independent stages at the same time (one per core by "
        "default): the same outputs and dvc.lock, in less wall time", _options, cli_run,
        params_help="unused: every stage reads the params of dvc.yaml (params.yaml)"))


_register()
