"""The package without the repo: packaged defaults, load_params' search order, params as a
path or a Params everywhere the env is made, the `satavoid` console script and its
pipeline/*.py shims, docs/api.md's examples, and a real install into a fresh venv."""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import gymnasium
import pytest
import yaml

import satavoid
import satavoid.config as config
from satavoid import ENV_ID
from satavoid.cli import SUBCOMMANDS, Subcommand, main, register
from satavoid.config import ConfigError, Params, load_params, read_yaml, resolve_params

REPO = Path(config.REPO_ROOT)
STAGES = {  # subcommand -> (pipeline script, options it must keep)
    "fetch-tle": ("fetch_tle.py", ["--params", "--out"]),
    "build-blueprints": ("build_blueprints.py", ["--params", "--out"]),
    "train-ppo": ("train_ppo.py", ["--params", "--out", "--work-dir", "--fresh"]),
    "train-dqn": ("train_dqn.py", ["--params", "--out", "--work-dir", "--fresh"]),
    "evaluate": ("evaluate.py", ["--params", "--no-mlflow"]),
    "report": ("report.py", ["--params", "--no-mlflow"]),
    "apply-profile": ("apply_profile.py", ["--params", "--set", "profile"]),
}


def _leaves(d, prefix=""):
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            yield from _leaves(v, key)
        else:
            yield key, v


# --------------------------------------------------------------------------- defaults
def test_packaged_defaults_equal_the_repo_params_yaml():
    packaged = Path(satavoid.__file__).parent / "defaults" / "params.yaml"
    assert config.PACKAGED_PARAMS == packaged.resolve()
    assert packaged.is_file(), f"{packaged} is missing: the installed package has no defaults"
    repo, shipped = dict(_leaves(read_yaml(REPO / "params.yaml"))), dict(_leaves(
        read_yaml(packaged)))
    differ = {k: (repo.get(k, "<absent>"), shipped.get(k, "<absent>"))
              for k in repo.keys() | shipped.keys() if repo.get(k, ...) != shipped.get(k, ...)}
    assert not differ, (
        f"src/satavoid/defaults/params.yaml differs from params.yaml (key: (repo, packaged)): "
        f"{differ}; sync it with `cp params.yaml src/satavoid/defaults/params.yaml`")
    assert load_params(packaged).model_dump() == Params().model_dump()


def test_packaged_defaults_and_the_console_script_are_declared():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    data = meta["tool"]["setuptools"]["package-data"]["satavoid"]
    assert "defaults/*.yaml" in data, "the packaged defaults are not package data"
    assert meta["project"]["scripts"] == {"satavoid": "satavoid.cli:main"}


def test_load_params_search_order(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # 1. the checkout's params.yaml when the working folder has none
    assert config.default_params_file() == REPO / "params.yaml"
    p = load_params()
    assert p.root == REPO and p.model_dump() == Params().model_dump()
    # 2. ./params.yaml first, its folder the root
    (tmp_path / "params.yaml").write_text("env:\n  max_steps: 77\n")
    assert config.default_params_file() == tmp_path / "params.yaml"
    p = load_params()
    assert p.env.max_steps == 77 and p.root == tmp_path
    # 3. an installed copy (no checkout), no ./params.yaml: the packaged defaults, with
    # relative paths taken from the working folder, never from the package's own folder
    (tmp_path / "params.yaml").unlink()
    monkeypatch.setattr(config, "CHECKOUT_PARAMS", None)
    assert config.default_params_file() == config.PACKAGED_PARAMS
    p = load_params()
    assert p.model_dump() == Params().model_dump()
    assert p.root == tmp_path
    assert p.path("data/blueprints") == tmp_path / "data" / "blueprints"
    # the packaged file named explicitly behaves the same
    assert load_params(config.PACKAGED_PARAMS).root == tmp_path


def test_resolve_params_takes_a_params_a_path_or_none(tmp_path, monkeypatch):
    f = tmp_path / "small.yaml"
    f.write_text("env:\n  max_steps: 61\n")
    base = Params()
    assert resolve_params(base) is base
    assert resolve_params(str(f)).env.max_steps == 61
    assert resolve_params(f).env.max_steps == 61
    monkeypatch.chdir(tmp_path)
    assert resolve_params(None).model_dump() == base.model_dump()
    with pytest.raises(TypeError, match="params must be a Params.*got dict"):
        resolve_params({"env": {"max_steps": 61}})
    with pytest.raises(ConfigError, match="nope.yaml"):
        resolve_params(tmp_path / "nope.yaml")


def test_gymnasium_make_takes_a_path_a_params_or_nothing(tmp_path, monkeypatch):
    f = tmp_path / "small.yaml"
    f.write_text("env:\n  max_steps: 61\n")
    env = gymnasium.make(ENV_ID, params=str(f))
    assert env.unwrapped.params.env.max_steps == 61
    env.close()
    p = Params()
    env = gymnasium.make(ENV_ID, params=p, split="eval")
    assert env.unwrapped.params is p and env.unwrapped.split == "eval"
    env.close()
    monkeypatch.chdir(tmp_path)  # no params.yaml here: the checkout's
    env = gymnasium.make(ENV_ID)
    obs, _ = env.reset(seed=5)
    assert env.unwrapped.params.model_dump() == p.model_dump()
    assert obs.shape == env.observation_space.shape
    env.close()


# --------------------------------------------------------------------------- CLI
def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: satavoid")
    for sub in STAGES:
        assert re.search(rf"^\s+{sub}\s+\S", out, re.M), f"{sub} not listed:\n{out}"


@pytest.mark.parametrize("sub", sorted(STAGES))
def test_each_subcommand_help_has_the_stage_options(sub, capsys):
    with pytest.raises(SystemExit) as ex:
        main([sub, "--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: satavoid {sub}")
    for opt in STAGES[sub][1]:
        assert re.search(rf"(^|\s){re.escape(opt)}\b", out), f"{sub}: {opt} missing:\n{out}"


def test_version(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["--version"])
    assert ex.value.code == 0
    assert capsys.readouterr().out.strip() == f"satavoid {satavoid.__version__}"
    assert importlib.metadata.version("satavoid") == satavoid.__version__


def test_no_subcommand_is_a_usage_error(capsys):
    assert main([]) == 2
    assert "usage: satavoid" in capsys.readouterr().err


def test_pipeline_scripts_are_shims_over_the_cli():
    """DVC runs `python pipeline/<stage>.py [options]`: the same parser as `satavoid <sub>`."""
    for sub, (script, _) in STAGES.items():
        path = REPO / "pipeline" / script
        code = [ln for ln in path.read_text().splitlines()
                if ln.strip() and not ln.lstrip().startswith("#")]
        assert f'"{sub}"' in path.read_text(), f"{script} does not call `satavoid {sub}`"
        assert len(code) <= 8, f"{script} is not a thin shim ({len(code)} lines of code)"
    out = subprocess.run([sys.executable, str(REPO / "pipeline" / "train_dqn.py"), "--help"],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: satavoid train-dqn") and "--work-dir" in out.stdout


def test_a_later_module_adds_a_subcommand_in_a_few_lines(capsys):
    seen = []

    def options(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--cdm-dir", required=True)

    def run(args: argparse.Namespace) -> int:
        seen.append((args.cdm_dir, args.params))
        return 3

    register(Subcommand("replay-demo", "replay a demo CDM series", options, run))
    try:
        with pytest.raises(ValueError, match="replay-demo.*already registered"):
            register(Subcommand("replay-demo", "again", options, run))
        assert main(["replay-demo", "--cdm-dir", "x", "--params", "p.yaml"]) == 3
        assert seen == [("x", "p.yaml")]
        with pytest.raises(SystemExit):
            main(["--help"])
        assert re.search(r"^\s+replay-demo\s+replay a demo", capsys.readouterr().out, re.M)
        # a run given as "module:function" is imported only when the subcommand runs
        register(Subcommand("lazy-demo", "lazy", None, "satavoid.nonexistent_mod:run"))
        with pytest.raises(ModuleNotFoundError, match="satavoid.nonexistent_mod"):
            main(["lazy-demo"])
    finally:
        SUBCOMMANDS.pop("replay-demo", None)
        SUBCOMMANDS.pop("lazy-demo", None)


def _fresh(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def test_extensions_register_exactly_the_subcommands_they_are_listed_with():
    """EXTENSIONS is what `satavoid <name>` uses to import only the extension it needs: it
    must name every subcommand each module registers, and nothing else."""
    got = json.loads(_fresh(
        "import importlib, json; from satavoid import cli; out = {}\n"
        "for m in cli.EXTENSIONS:\n"
        "    before = set(cli.SUBCOMMANDS); importlib.import_module(m)\n"
        "    out[m] = sorted(set(cli.SUBCOMMANDS) - before)\n"
        "print(json.dumps(out))"))
    from satavoid.cli import EXTENSIONS
    assert got == {m: sorted(names) for m, names in EXTENSIONS.items()}


OP_EVAL, ROBUST = "satavoid.operational.evaluate", "satavoid.evaluation.robustness"


@pytest.mark.parametrize("argv, loaded", [
    (["report", "--help"], []),
    (["operational-train", "--help"], []),
    (["operational-eval", "--help"], [OP_EVAL]),  # its options come from there
    (["evaluate-robustness", "--help"], [ROBUST]),
    (["repro", "--help"], ["satavoid.repro"]),
    (["--help"], [OP_EVAL, ROBUST, "satavoid.repro", "satavoid.sweep.cli"]),
])
def test_a_subcommand_imports_no_other_subcommands_code(argv, loaded):
    """A stage (`satavoid <name>`) loads its own code only: neither the extensions that
    register other subcommands nor the modules other subcommands' options import (before,
    every stage loaded the operational evaluation, the sweep engine and the scheduler, so
    none of its dvc.yaml deps lists could be complete)."""
    got = json.loads(_fresh(
        "import contextlib, io, json, sys; from satavoid import cli\n"
        f"with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        f"    cli.main({argv!r})\n"
        "mods = ['satavoid.operational.evaluate', *cli.EXTENSIONS]\n"
        "print(json.dumps(sorted(m for m in mods if m in sys.modules)))"))
    assert got == sorted(loaded)


def test_a_params_error_is_one_clean_message(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env:\n  max_stepz: 10\n")
    assert main(["build-blueprints", "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "satavoid build-blueprints: error:" in err and "env.max_stepz" in err
    assert "Traceback" not in err
    assert not (tmp_path / "data").exists()


def test_build_blueprints_writes_under_the_params_folder(tmp_path, capsys, monkeypatch):
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "params.yaml").write_text(yaml.safe_dump({"scenario": {
        "n_debris": [2, 3], "train": {"seed": 1, "episodes": 2},
        "validation": {"seed": 2, "episodes": 1}, "eval": {"seed": 3, "episodes": 2}}}))
    monkeypatch.chdir(tmp_path)
    assert main(["build-blueprints", "--params", str(proj / "params.yaml")]) == 0
    assert "eval: 2 episodes" in capsys.readouterr().out
    assert (proj / "data" / "blueprints" / "manifest.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["proj"]


def test_apply_profile(tmp_path, capsys):
    base = tmp_path / "params.yaml"
    shutil.copy(REPO / "params.yaml", base)
    profile = tmp_path / "small.yaml"
    profile.write_text("env:\n  max_steps: 60\nscenario:\n  eval: {seed: 3003, episodes: 24}\n")
    assert main(["apply-profile", str(profile), "--params", str(base),
                 "--set", "training.ppo.n_envs=4"]) == 0
    p = load_params(base)
    assert (p.env.max_steps, p.scenario.eval.episodes, p.training.ppo.n_envs) == (60, 24, 4)
    assert p.scenario.train.episodes == 2000  # untouched keys kept
    assert base.read_text().startswith("# generated by `satavoid apply-profile`")
    # a bad override is refused, naming the key, and the file is left as it was
    before = base.read_text()
    assert main(["apply-profile", str(profile), "--params", str(base),
                 "--set", "env.max_stepz=3"]) == 2
    assert "env.max_stepz" in capsys.readouterr().err
    assert main(["apply-profile", str(profile), "--params", str(base),
                 "--set", "env.max_steps"]) == 2
    assert "KEY=YAML" in capsys.readouterr().err
    assert base.read_text() == before
    # no params file yet (an installed package): it starts from the packaged defaults
    new = tmp_path / "new" / "params.yaml"
    new.parent.mkdir()
    assert main(["apply-profile", str(profile), "--params", str(new)]) == 0
    assert "packaged defaults" in capsys.readouterr().out
    assert load_params(new).env.max_steps == 60
    assert load_params(new).scenario.train.episodes == 2000


def test_smoke_profile_through_the_shim(tmp_path):
    """What .ci/repro_check.sh runs, on a copy of params.yaml."""
    base = tmp_path / "params.yaml"
    shutil.copy(REPO / "params.yaml", base)
    out = subprocess.run([sys.executable, str(REPO / "pipeline" / "apply_profile.py"),
                          str(REPO / "params-smoke.yaml"), "--params", str(base),
                          "--set", f"tle.snapshot_dir={tmp_path}"],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    p = load_params(base)
    assert p.env.max_steps == 60 and p.tle.snapshot_dir == str(tmp_path)


# --------------------------------------------------------------------------- docs
def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), re.S | re.M)


def _sb3_example() -> str:
    blocks = [b for b in _python_blocks(REPO / "docs" / "api.md") if "stable_baselines3" in b]
    assert len(blocks) == 1, "docs/api.md must hold exactly one Stable-Baselines3 example"
    return blocks[0]


def test_docs_api_examples_run(tmp_path):
    blocks = _python_blocks(REPO / "docs" / "api.md")
    assert len(blocks) >= 6, f"docs/api.md has {len(blocks)} python blocks"
    script = tmp_path / "api_examples.py"
    script.write_text("\n\n".join(blocks))
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, str(script)], cwd=work, capture_output=True,
                         text=True, timeout=240, env=env)
    assert out.returncode == 0, f"docs/api.md examples failed:\n{out.stdout}\n{out.stderr}"
    # the examples' outputs land in the working folder (a dict's params resolve against it)
    assert (work / "data" / "blueprints" / "manifest.json").is_file()
    assert (work / "reports" / "metrics.json").is_file()


def test_sb3_example_is_short_and_readme_matches_it():
    ex = _sb3_example()
    lines = [ln for ln in ex.splitlines() if ln.strip()]
    assert len(lines) <= 12, f"the SB3 example has {len(lines)} lines"
    readme = [b for b in _python_blocks(REPO / "README.md") if "stable_baselines3" in b]
    for block in readme:  # once README carries it, it is the same example
        assert block == ex, "README.md's SB3 example differs from docs/api.md's"


@pytest.mark.slow
@pytest.mark.skipif(bool(os.environ.get("SATAVOID_SKIP_VENV_TEST")),
                    reason="SATAVOID_SKIP_VENV_TEST is set (pip unavailable)")
def test_installed_package_works_outside_the_repo(tmp_path):
    """`pip install` the project into a fresh venv and use it from an empty folder: no
    params.yaml there, no checkout to fall back on, only the installed copy."""
    src = tmp_path / "source"  # a copy: building in place would write build/ into the repo
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.nbi", "*.nbc", "*.pyc")
    shutil.copytree(REPO / "src", src / "src", ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=60)
    py = venv / "bin" / "python"
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    # the project's dependencies (and pip, setuptools) from the dev venv, appended after the
    # new venv's own site-packages; a plain path line: that folder's .pth files (the
    # editable install pointing at the checkout) are not processed
    deps = sysconfig.get_path("purelib")
    (Path(site) / "satavoid_deps.pth").write_text(f"{deps}\n")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "PYTHONSAFEPATH")}
    env.update(PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}", MPLBACKEND="Agg",
               PIP_DISABLE_PIP_VERSION_CHECK="1")
    out = subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                          "--no-index", "--ignore-installed", str(src)],
                         capture_output=True, text=True, timeout=180, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    shutil.rmtree(src)  # nothing left to import but the installed copy
    empty = tmp_path / "empty"
    empty.mkdir()
    probe = ("import satavoid, satavoid.config as c\n"
             "print(satavoid.__file__)\nprint(c.default_params_file())\n"
             "print(c.CHECKOUT_PARAMS)\nprint(c.load_params().root)\n")
    out = subprocess.run([py, "-c", probe], capture_output=True, text=True, env=env, cwd=empty,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    where, params_file, checkout, root = out.stdout.split("\n")[:4]
    assert Path(where).is_relative_to(venv), f"imported {where}, not the venv's copy"
    assert Path(params_file) == Path(site) / "satavoid" / "defaults" / "params.yaml"
    assert checkout == "None" and Path(root) == empty
    (empty / "sb3_example.py").write_text(_sb3_example())
    out = subprocess.run([py, "sb3_example.py"], capture_output=True, text=True, env=env,
                         cwd=empty, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    def satavoid_cmd(*args: str) -> str:
        out = subprocess.run([venv / "bin" / "satavoid", *args], capture_output=True, text=True,
                             env=env, cwd=empty, timeout=120)
        assert out.returncode == 0, out.stderr
        return out.stdout

    usage = satavoid_cmd("--help")
    assert all(re.search(rf"^\s+{sub}\s", usage, re.M) for sub in STAGES), usage
    assert satavoid_cmd("--version").strip() == f"satavoid {satavoid.__version__}"
    assert satavoid_cmd("train-ppo", "--help").startswith("usage: satavoid train-ppo")
    assert sorted(p.name for p in empty.iterdir()) == ["sb3_example.py"]
