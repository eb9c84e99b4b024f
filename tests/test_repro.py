"""`satavoid repro`: the stage scheduler (on a simulated clock) and the DVC front-end on a
toy DVC project (real `dvc repro` processes, two at a time)."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from satavoid import repro as R

DVC = (str(Path(sys.executable).parent / "dvc"),)


# --------------------------------------------------------------------------- scheduler
def _dag(edges: dict[str, tuple[str, ...]], minutes: dict[str, float]) -> R.Dag:
    order = tuple(minutes)
    return R.Dag(order, {s: frozenset(edges.get(s, ())) for s in order}, dict(minutes))


class SimClock:
    """Stages that take `dur[s]` simulated minutes and exit with `status.get(s, 0)`."""

    def __init__(self, dur, status=None):
        self.t, self.dur, self.status = 0.0, dur, status or {}
        self.spans: dict[str, list[float]] = {}
        self.max_running = 0

    def start(self, s):
        self.spans[s] = [self.t, self.t + self.dur[s]]
        return s

    def poll(self, s):
        return self.status.get(s, 0) if self.t >= self.spans[s][1] else None

    def sleep(self, dt):
        running = sum(1 for a, b in self.spans.values() if a <= self.t < b)
        self.max_running = max(self.max_running, running)
        self.t += dt

    def run(self, dag, jobs):
        return R.schedule(dag, jobs, self.start, self.poll, wait_s=0.25, clock=lambda: self.t,
                          sleep=self.sleep)


# the repository's DAG shape: a paper chain and two long operational trainings
EDGES = {"bp": ("fetch",), "ppo": ("bp",), "dqn": ("bp",), "eval": ("bp", "ppo", "dqn"),
         "report": ("eval",), "robust": ("fetch", "ppo", "dqn"),
         "op_eval": ("op_ppo", "op_dqn")}
MIN = {"fetch": 1, "bp": 2, "ppo": 13, "dqn": 4, "eval": 4, "report": 1, "op_ppo": 23,
       "op_dqn": 28, "op_eval": 3, "robust": 8}


def test_every_stage_runs_once_after_its_upstream_and_at_most_jobs_at_once():
    dag = _dag(EDGES, MIN)
    for jobs in (1, 2, 3):
        sim = SimClock(MIN)
        done = sim.run(dag, jobs)
        assert set(done) == set(MIN) and all(o.status == 0 for o in done.values())
        assert sim.max_running <= jobs
        for s, ups in dag.upstream.items():
            assert all(sim.spans[u][1] <= sim.spans[s][0] for u in ups), s
    sim1 = SimClock(MIN)
    sim1.run(dag, 1)
    assert max(b for _, b in sim1.spans.values()) == sum(MIN.values())  # serial: the sum


def test_critical_path_first_gives_the_short_makespan():
    """Longest path first starts both operational trainings at once; dvc.yaml order
    (fetch first) would leave the 28-min training for last (makespan 55 instead of 47)."""
    dag = _dag(EDGES, MIN)
    assert dag.priority()["op_dqn"] == 31 and dag.priority()["fetch"] == 24
    sim = SimClock(MIN)
    sim.run(dag, 2)
    assert sim.spans["op_dqn"][0] == 0 and sim.spans["op_ppo"][0] == 0
    assert max(b for _, b in sim.spans.values()) == pytest.approx(47, abs=0.5)


def test_a_failure_starts_nothing_new_but_lets_the_running_stages_finish():
    dag = _dag(EDGES, MIN)
    sim = SimClock(MIN, status={"bp": 2})
    done = sim.run(dag, 2)
    assert done["bp"].status == 2
    # op_dqn was running when bp failed (at 26) and is not cut short; op_eval, which
    # needs it, does not start after the failure
    assert done["op_dqn"].status == 0 and done["op_dqn"].wall_s == 28
    assert done["op_ppo"].status == 0
    assert not {"ppo", "dqn", "eval", "report", "robust", "op_eval"} & set(done)


def test_closure_and_errors():
    dag = _dag(EDGES, MIN)
    sub = dag.closure(["eval"])
    assert set(sub.order) == {"fetch", "bp", "ppo", "dqn", "eval"}
    assert sub.order == tuple(s for s in dag.order if s in sub.order)
    with pytest.raises(R.ReproError, match="not a stage of dvc.yaml: nope"):
        dag.closure(["nope"])
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        R.schedule(dag, 0, lambda s: s, lambda h: 0)


# --------------------------------------------------------------------------- dvc front-end
STAGE = (f"{sys.executable} -c \"import json, sys, time; t0 = time.time(); "
         "time.sleep(float(sys.argv[2])); "
         "json.dump([t0, time.time()], open(sys.argv[1], 'w')); sys.exit(int(sys.argv[3]))\"")


def _project(tmp_path: Path, stages: dict) -> Path:
    root = tmp_path / "proj"
    root.mkdir()
    subprocess.run([*DVC, "init", "--no-scm", "-q"], cwd=root, check=True)
    lines = ["stages:"]
    for name, (sleep_s, status, deps, minutes) in stages.items():
        lines.append(f"  {name}:")
        if minutes is not None:
            lines.append(f"    meta: {{minutes: {minutes}}}")
        lines.append(f"    cmd: {STAGE} {name}.json {sleep_s} {status}")
        if deps:
            lines.append("    deps: [" + ", ".join(f"{d}.json" for d in deps) + "]")
        lines.append(f"    outs: [{name}.json]")
    (root / "dvc.yaml").write_text("\n".join(lines) + "\n")
    return root


def _run(root, **kw):
    out = io.StringIO()
    rc = R.run(root, dvc=DVC, out=out, **kw)
    return rc, out.getvalue()


def _span(root, s):
    return json.loads((root / f"{s}.json").read_text())


def test_independent_stages_run_at_the_same_time_and_the_lock_is_complete(tmp_path):
    root = _project(tmp_path, {"a": (3, 0, (), 5), "b": (3, 0, (), 5),
                               "c": (0, 0, ("a", "b"), None)})
    rc, text = _run(root, jobs=2)
    assert rc == 0, text
    (a0, a1), (b0, b1), (c0, _) = _span(root, "a"), _span(root, "b"), _span(root, "c")
    assert a0 < b1 and b0 < a1  # a and b overlapped
    assert c0 >= max(a1, b1)
    lock = (root / "dvc.lock").read_text()
    assert all(f"\n  {s}:" in lock for s in "abc")
    st = subprocess.run([*DVC, "status", "--quiet"], cwd=root)
    assert st.returncode == 0
    assert (root / ".cache" / "repro" / "a.log").is_file()
    rc, text = _run(root, jobs=2)  # nothing changed: every stage is skipped by DVC
    assert rc == 0 and text.count("unchanged") >= 3, text
    assert _span(root, "a") == [a0, a1]


def test_a_failed_stage_stops_its_branch_and_keeps_the_other(tmp_path):
    root = _project(tmp_path, {"bad": (0, 3, (), 1), "good": (2, 0, (), 1),
                               "after": (0, 0, ("bad",), 1)})
    rc, text = _run(root, jobs=2)
    assert rc == 1
    assert re.search(r"FAILED \(exit \d+\): bad, ", text) and "-- bad failed" in text
    assert "exited with 3" in text  # the failed stage's log tail
    assert "| after | not started |" in text
    lock = (root / "dvc.lock").read_text()
    assert "\n  good:" in lock and "\n  bad:" not in lock  # good's run is recorded
    assert not (root / "after.json").exists()


def test_a_bad_estimate_names_the_stage(tmp_path):
    root = _project(tmp_path, {"a": (0, 0, (), "soon")})
    with pytest.raises(R.ReproError, match="stage a: meta.minutes must be a positive"):
        R.load_dag(root)


def test_the_repository_dag_has_an_estimate_for_every_stage():
    dag = R.load_dag(Path(__file__).resolve().parents[1])
    text = (Path(__file__).resolve().parents[1] / "dvc.yaml").read_text()
    assert set(dag.order) >= {"train_operational_dqn", "evaluate_robustness"}
    assert text.count("meta: {minutes:") == len(dag.order)
    prio = dag.priority()
    # the two operational trainings are the longest paths: they start first
    assert sorted(prio, key=prio.get)[-2:] == ["train_operational_ppo", "train_operational_dqn"]


def test_cli_rejects_zero_jobs(capsys):
    from satavoid.cli import main

    assert main(["repro", "--jobs", "0"]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err

