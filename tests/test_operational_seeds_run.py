"""`satavoid operational-seeds` end to end on a tiny study (satavoid.operational.seeds.run):
two PPO seeds trained with the v2 recipe from a params file, evaluated with the rule on the
same events; the summary agrees with the per-model metrics it was made from, the seeds are
different trainings, and a second run reuses the trainings and writes the same summary."""

from __future__ import annotations

import json
import zipfile

import yaml

from satavoid.operational import criteria as C
from satavoid.operational import seeds as SD
from satavoid.operational.env import HISTORY_FEATURES
from tests.conftest import make_params

N = 40
SMALL_PPO = {"total_timesteps": 1344, "n_envs": 4, "rollout_episodes": 2, "batch_size": 84,
             "n_epochs": 2}
V2 = {"history_features": True, "w_unnecessary": 1.0, "late_start_fraction": 0.2,
      "late_start_cdms": 3}


def test_seed_study_end_to_end_and_resume(tmp_path, capsys):
    params = make_params({"operational": {"events": N, "chunk_events": N, "env": V2,
                                          "learned": {"ppo": SMALL_PPO}}})
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params.model_dump(mode="json"), sort_keys=False))
    work, out = tmp_path / "work", tmp_path / "out"
    seeds = [1, 2]
    first = SD.run(params, str(path), seeds, ["ppo"], work=work, out=out, progress=False)
    log1 = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    metrics = json.loads((work / "metrics.json").read_text())
    assert summary["info"]["params_hash"] == params.hash() and summary["info"]["events"] == N
    # the recipe it trained with is in the summary and the table, not only behind the hash
    assert {k: summary["info"]["training_env"][k] for k in V2} == V2
    assert summary["info"]["training_env"] == params.operational.env.model_dump(mode="json")
    assert "history_features True, w_unnecessary 1.0, late_start_fraction 0.2" in (
        out / "table.md").read_text()
    rule = C.flat_metrics(metrics["rule_based"], metrics["rule_based"])
    assert summary["rule_based"] == rule
    ppo = summary["algorithms"]["ppo"]
    rows = {}
    for s in seeds:
        m = metrics[f"ppo-seed{s}"]
        rows[s] = C.flat_metrics(m, metrics["rule_based"])
        assert ppo["seeds"][str(s)] == rows[s]
        assert ppo["checks"][str(s)] == C.beats_rule(rows[s], rule)
        with zipfile.ZipFile(work / "models" / f"ppo-seed{s}" / "model.zip") as zf:
            spec = json.loads(zf.read("satavoid.json"))
        assert spec["params_hash"] == params.hash()
        assert spec["features"][-len(HISTORY_FEATURES):] == [f[0] for f in HISTORY_FEATURES]
    mean = sum(rows[s]["dv_cmps_mean"] for s in seeds) / len(seeds)
    assert abs(ppo["stats"]["dv_cmps_mean"]["mean"] - mean) <= 1e-12 * max(mean, 1e-300)
    assert ppo["pass_all_seeds"] == all(c["pass"] for c in ppo["checks"].values())
    # two trainings, not one copied: the seeds' saved weights differ
    z1, z2 = ((work / "models" / f"ppo-seed{s}" / "model.zip").read_bytes() for s in seeds)
    assert z1 != z2
    assert "All seeds pass" in (out / "table.md").read_text()
    assert '"skipped": true' not in log1
    # a second run finds both trainings done (same params hash and seed) and reproduces
    second = SD.run(params, str(path), seeds, ["ppo"], work=work, out=out, progress=False)
    log2 = capsys.readouterr().out
    assert log2.count('"skipped": true') == len(seeds)
    assert second == first
    assert json.loads((out / "summary.json").read_text()) == summary


def _children(pid: int) -> set[int]:
    from pathlib import Path

    out: set[int] = set()
    for t in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(x) for x in (t / "children").read_text().split()}
        except OSError:
            pass
    return out


def test_sigterm_stops_the_training_workers(tmp_path):
    """A SIGTERM to the study's process alone (what `kill PID`, a queue or CI send) stops
    its training workers too, instead of leaving them training unwatched."""
    import os
    import signal
    import subprocess
    import sys
    import time

    long_ppo = {**SMALL_PPO, "total_timesteps": 10_000_000}
    params = make_params({"operational": {"events": N, "chunk_events": N,
                                          "learned": {"ppo": long_ppo}}})
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params.model_dump(mode="json"), sort_keys=False))
    code = ("import sys; from satavoid.config import resolve_params; "
            "from satavoid.operational import seeds as SD; "
            f"SD.run(resolve_params({str(path)!r}), {str(path)!r}, [1, 2], ['ppo'], "
            f"work={str(tmp_path / 'work')!r}, out={str(tmp_path / 'out')!r}, jobs=2, "
            "progress=False)")
    p = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(_children(p.pid)) < 2:
            time.sleep(0.5)
        kids = _children(p.pid)
        assert len(kids) >= 2, "the study did not start its workers"
        time.sleep(3)  # the workers are training
        assert p.poll() is None
        os.kill(p.pid, signal.SIGTERM)  # the parent only, not its group
        assert p.wait(timeout=60) != 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(_zombie_or_alive(k) for k in kids):
            time.sleep(0.5)
        alive = [k for k in kids if _zombie_or_alive(k)]
        assert not alive, f"workers {alive} still run after the study was stopped"
        assert not (tmp_path / "work" / "models" / "ppo-seed1").exists()  # nothing half-done
    finally:  # the study's session: its workers too, whatever the test found
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()


def _zombie_or_alive(pid: int) -> bool:
    """True while `pid` runs (a reaped or zombie process counts as stopped)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_failed_pool_stops_its_workers_and_no_other_child(tmp_path):
    """`_train_pool` interrupted or failing stops the pool's own workers, not every child
    of the calling process (it once terminated all of `multiprocessing.active_children()`)."""
    import multiprocessing
    import time

    import pytest

    from satavoid.config import ConfigError

    bystander = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(120,))
    others = set(multiprocessing.active_children())  # other tests' children, if any
    bystander.start()
    try:
        with pytest.raises(ConfigError):  # the worker cannot read the params file
            SD._train_pool([(str(tmp_path / "missing.yaml"), "ppo", 1, str(tmp_path / "o"))],
                           1)
        assert bystander.is_alive(), "the pool stopped a child that was not its own"
        assert set(multiprocessing.active_children()) - others == {bystander}  # worker gone
    finally:
        bystander.terminate()
        bystander.join(10)
