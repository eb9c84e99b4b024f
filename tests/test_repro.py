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


def test_the_plan_beats_critical_path_first_on_the_repository_dag():
    """Critical path first starts both operational trainings at once and leaves the paper
    branch's serial chain (fetch -> bp -> ppo -> robust) for last: 47 min on these
    estimates. The plan starts that chain beside the longer training: 44 min."""
    dag = _dag(EDGES, MIN)
    prio = dag.priority()
    assert prio["op_dqn"] == 31 and prio["fetch"] == 24
    cp = sorted(dag.order, key=lambda s: -prio[s])
    assert dag.makespan(2, cp) == 47
    plan = dag.plan(2)
    assert sorted(plan) == sorted(dag.order) and dag.makespan(2, plan) == 44
    sim = SimClock(MIN)
    sim.run(dag, 2)  # the scheduler follows the plan
    assert sim.spans["op_dqn"][0] == 0 and sim.spans["fetch"][0] == 0
    assert max(b for _, b in sim.spans.values()) == pytest.approx(44, abs=0.5)
    assert dag.plan(1) == tuple(cp)  # one at a time: any topological order takes the sum


@pytest.mark.parametrize("seed", range(12))
def test_the_plan_is_the_shortest_list_schedule(seed):
    """On random 6-stage DAGs the plan's makespan is the minimum over all 720 start
    orders (every non-delay schedule is the list schedule of its start order)."""
    import itertools
    import random

    rng = random.Random(seed)
    names = [f"s{i}" for i in range(6)]
    edges = {n: tuple(u for u in names[:i] if rng.random() < 0.35)
             for i, n in enumerate(names)}
    dag = _dag(edges, {n: rng.randint(1, 9) for n in names})
    jobs = rng.choice([2, 3])
    best = min(dag.makespan(jobs, p) for p in itertools.permutations(names))
    assert dag.makespan(jobs, dag.plan(jobs)) == best


def test_a_failure_starts_nothing_new_but_lets_the_running_stages_finish():
    dag = _dag(EDGES, MIN)
    sim = SimClock(MIN, status={"bp": 2})
    done = sim.run(dag, 2)
    assert done["bp"].status == 2
    # op_dqn was running when bp failed (at 3) and is not cut short; op_ppo, ready but
    # not started then, and everything downstream do not start after the failure
    assert sim.spans["bp"][1] == 3
    assert done["op_dqn"].status == 0 and done["op_dqn"].wall_s == 28
    assert not {"op_ppo", "ppo", "dqn", "eval", "report", "robust", "op_eval"} & set(done)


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
    # on the measured minutes the paper chain (fetch -> blueprints -> PPO -> robustness)
    # is the longest path: it starts at once, beside the longer operational training
    cp = sorted(dag.order, key=lambda s: -prio[s])
    assert cp[0] == "fetch_tle"
    assert dag.makespan(2, dag.plan(2)) <= dag.makespan(2, cp)
    sim = SimClock(dag.minutes)
    sim.run(dag, 2)
    assert {s for s, (t0, _) in sim.spans.items() if t0 == 0} == {"fetch_tle",
                                                                   "train_operational_dqn"}


def test_cli_rejects_zero_jobs(capsys):
    from satavoid.cli import main

    assert main(["repro", "--jobs", "0"]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err



def test_stages_at_once_share_a_new_sqlite_store(tmp_path):
    """Three processes that start tracking at the same instant on a store that does not
    exist yet (the first stages `satavoid repro` starts on a fresh clone): each creates its
    run, none trips over another's schema creation."""
    import os
    import time

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    go = time.time() + 8.0  # past every process's imports
    code = ("import sys, time; import mlflow; from satavoid.config import load_params; "
            "from satavoid.tracking import check_tracking, start_run; p = load_params(); "
            "time.sleep(max(0.0, float(sys.argv[1]) - time.time())); check_tracking(p)\n"
            "with start_run(p, 'stage' + sys.argv[2]):\n    mlflow.log_metric('m', 1.0)")
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    procs = [subprocess.Popen([sys.executable, "-c", code, str(go), str(i)], env=env,
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for i in range(3)]
    outs = [p.communicate(timeout=300)[0].decode(errors="replace") for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], "\n".join(outs)
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    runs = [r for e in client.search_experiments() for r in client.search_runs([e.experiment_id])]
    assert sorted(r.data.tags["stage"] for r in runs) == ["stage0", "stage1", "stage2"]


def test_log_names_of_any_stage_address():
    assert R._log_name("train_ppo") == "train_ppo.log"
    assert R._log_name("sub/dvc.yaml:train@1") == "sub_dvc.yaml_train@1.log"
