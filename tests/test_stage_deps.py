"""dvc.yaml's operational stages list their code dependencies (the training stages file by
file, so that an edit to the report or the CDM writer does not retrain both models): every
satavoid module a real run of the stage loads must be covered by the stage's deps, or an
edit to it would leave a stale model or report that `dvc repro` calls up to date."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).parents[1]
N = 40
# tiny trainings (the sizes of tests/test_operational_decision.py), the last chance on so
# its code path is loaded too
SMALL = {"ppo": {"total_timesteps": 1344, "n_envs": 4, "rollout_episodes": 2, "batch_size": 84,
                 "n_epochs": 2, "last_chance_log10": -5.0},
         "dqn": {"total_timesteps": 1200, "n_envs": 4, "learning_starts": 200,
                 "buffer_size": 2000, "select_every_steps": 400, "last_chance_log10": -5.0},
         "validation_events": N}

# the stage's own calls in a fresh interpreter (satavoid.cli's operational-train: resolve_params
# then train; operational-eval: resolve_params then report.run_stage); the satavoid modules
# loaded by the end are the stage's code. This runs the trainings with the last chance on,
# which the smoke DAG of the CI's check (.ci/check_deps.py, every stage) does not.
PROBE = """
import json, sys
from satavoid.config import resolve_params
what, params_path, out, *models = sys.argv[1:]
params = resolve_params(params_path)
if what == "evaluate":
    from satavoid.operational.evaluate import CLASSICAL
    from satavoid.operational.report import run_stage
    ms = dict(m.split("=") for m in models)
    run_stage(params, out_dir=out, n_events=N_EVENTS, controllers=CLASSICAL + tuple(ms),
              progress=False, models=ms)
else:
    from satavoid.operational.train import train
    train(params, what, out, progress=False)
files = sorted({m.__file__ for n, m in list(sys.modules.items())
                if n.split(".")[0] == "satavoid" and getattr(m, "__file__", None)})
print("MODULES " + json.dumps(files))
""".replace("N_EVENTS", str(N))


@functools.cache
def _check_deps():
    """.ci/check_deps.py (the CI's check of every stage on the smoke DAG): its rules, loaded
    once."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("check_deps", ROOT / ".ci" / "check_deps.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _covered(rel: str, deps: list[str]) -> bool:
    return _check_deps().covered(rel, deps)


def _probe(tmp: Path, *args: str) -> list[str]:
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp), "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=tmp, env=env,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    line = next(x for x in r.stdout.splitlines() if x.startswith("MODULES "))
    return [_check_deps().package_path(f) for f in json.loads(line[len("MODULES "):])]


def _deps(stage: str) -> list[str]:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"][stage]["deps"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Both tiny trainings, then the evaluation with their models: the modules each loaded."""
    from tests.conftest import make_params

    tmp = tmp_path_factory.mktemp("stage-deps")
    params = make_params({"operational": {"chunk_events": N, "learned": SMALL},
                          "tracking": {"tracking_uri": f"sqlite:///{tmp / 'mlflow.db'}",
                                       "experiment_name": "stage-deps-test"}})
    path = tmp / "params.yaml"
    path.write_text(yaml.safe_dump(params.model_dump(mode="json"), sort_keys=False))
    out = {algo: _probe(tmp, algo, str(path), str(tmp / algo)) for algo in ("ppo", "dqn")}
    for algo in ("ppo", "dqn"):
        assert (tmp / algo / "model.zip").is_file()  # it really trained
    out["evaluate"] = _probe(tmp, "evaluate", str(path), str(tmp / "report"),
                             *(f"{a}={tmp / a / 'model.zip'}" for a in ("ppo", "dqn")))
    assert (tmp / "report" / "metrics.json").is_file()
    return out


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_every_module_an_operational_training_loads_is_a_stage_dependency(algo, runs):
    rel, deps = runs[algo], _deps(f"train_operational_{algo}")
    assert "src/satavoid/operational/train.py" in rel and len(rel) > 20
    assert {"pipeline/train_operational.py", "src/satavoid/cli.py"} <= set(deps)
    missing = [f for f in rel if not _covered(f, deps)]
    assert not missing, f"train_operational_{algo} loads {missing}, not in its dvc.yaml deps"
    # and the list is kept narrow: the report and the CDM writer are not training code
    for f in ("report.py", "cdm_out.py"):
        assert f"src/satavoid/operational/{f}" not in rel
        assert not _covered(f"src/satavoid/operational/{f}", deps)


def test_every_module_the_operational_evaluation_loads_is_a_stage_dependency(runs):
    rel, deps = runs["evaluate"], _deps("evaluate_operational")
    assert "src/satavoid/operational/report.py" in rel  # the learned models were flown too
    assert "src/satavoid/operational/decision.py" in rel
    assert {"pipeline/evaluate_operational.py", "src/satavoid/cli.py"} <= set(deps)
    missing = [f for f in rel if not _covered(f, deps)]
    assert not missing, f"evaluate_operational loads {missing}, not in its dvc.yaml deps"


def test_the_ci_check_fails_on_a_missing_dep_and_on_a_stage_without_records(tmp_path):
    mod = _check_deps()
    stages = {"a": {"cmd": "python pipeline/a.py x", "deps": ["src/satavoid/env", "b.py"]},
              "b": {"cmd": "python pipeline/b.py", "deps": ["src/satavoid/simd.py"]}}
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}))
    log = tmp_path / "log"
    log.mkdir()

    def rec(name, argv, files):
        mods = [f"/elsewhere/src/{f}" for f in files]  # an editable install's checkout
        (log / f"{name}.json").write_text(json.dumps({"argv": argv, "cwd": str(tmp_path),
                                                      "modules": mods}))

    rec("1", ["pipeline/a.py", "x"], ["satavoid/env/core.py"])
    assert mod.main(tmp_path, log) == 1  # stage b has no record
    rec("2", ["pipeline/b.py"], ["satavoid/simd.py"])
    assert mod.main(tmp_path, log) == 0
    rec("3", ["pipeline/a.py", "x"], ["satavoid/envx.py"])  # not inside src/satavoid/env
    assert mod.main(tmp_path, log) == 1
    (log / "3.json").unlink()
    rec("4", ["pipeline/c.py"], [])  # no stage runs this
    assert mod.main(tmp_path, log) == 1
