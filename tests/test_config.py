import pytest
import yaml
from pydantic import ValidationError

from satavoid.config import DEFAULT_PARAMS, ConfigError, Params, load_params, parse_params


def test_repo_params_yaml_matches_schema_defaults():
    p = load_params(DEFAULT_PARAMS)
    assert isinstance(p, Params)
    assert p.physics.max_thrust_mps2 == 0.15
    assert p.training.ppo.net_arch == (256, 256, 128)


@pytest.mark.parametrize(
    "data, key",
    [
        ({"physics": {"integrater": "rk4"}}, "physics.integrater"),
        ({"physics": {"max_thrust_mps2": -1}}, "physics.max_thrust_mps2"),
        ({"physics": {"integrator": "leapfrog"}}, "physics.integrator"),
        ({"scenario": {"collision": {"probability": 1.5}}}, "scenario.collision.probability"),
        ({"reward": {"train": {"survival": "lots"}}}, "reward.train"),
        ({"training": {"ppo": {"n_steps": 0}}}, "training.ppo.n_steps"),
        ({"evaluation": {"controllers": ["ppo", "magic"]}}, "evaluation.controllers"),
        ({"bogus_section": {}}, "bogus_section"),
    ],
)
def test_bad_keys_are_named(data, key):
    with pytest.raises(ConfigError) as err:
        parse_params(data)
    assert key in str(err.value)


def test_cross_field_checks():
    with pytest.raises(ConfigError, match="control_interval_s"):
        parse_params({"physics": {"control_interval_s": 10, "integration_step_s": 3}})
    with pytest.raises(ConfigError, match="n_debris"):
        parse_params({"scenario": {"n_debris": [5, 2]}})
    with pytest.raises(ConfigError, match="obs_debris"):
        parse_params({"env": {"obs_debris": 50}})


def test_params_are_frozen_and_hash_is_stable(tmp_path):
    p = Params()
    with pytest.raises(ValidationError):
        p.physics.j2 = False  # type: ignore[misc]
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(p.model_dump(mode="json")))
    assert load_params(f).hash() == p.hash()
    assert parse_params({"seed": 1}).hash() != p.hash()


def test_missing_file_is_clear(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_params(tmp_path / "nope.yaml")


def test_partial_hash_covers_only_its_keys():
    from pathlib import Path

    from satavoid.scenario.store import BLUEPRINT_PARAM_KEYS

    p = Params()
    keys = BLUEPRINT_PARAM_KEYS
    # a training knob leaves the blueprint hash alone; a scenario or env.max_steps knob moves it
    assert parse_params({"training": {"ppo": {"seed": 99}}}).hash(keys) == p.hash(keys)
    assert parse_params({"training": {"ppo": {"seed": 99}}}).hash() != p.hash()
    assert parse_params({"scenario": {"margin_m": 6.0}}).hash(keys) != p.hash(keys)
    assert parse_params({"env": {"max_steps": 500}}).hash(keys) != p.hash(keys)
    assert parse_params({"env": {"position_scale_m": 1.0}}).hash(keys) == p.hash(keys)
    with pytest.raises(KeyError, match="env.nope"):
        p.hash(("env.nope",))
    # the keys are exactly the build_blueprints stage's params in dvc.yaml
    dvc = yaml.safe_load((Path(__file__).parents[1] / "dvc.yaml").read_text())
    assert tuple(dvc["stages"]["build_blueprints"]["params"]) == keys


def test_every_dvc_stage_param_exists_in_params_yaml():
    """A params key listed in dvc.yaml that params.yaml lacks stops `dvc repro` mid-run."""
    from pathlib import Path

    root = Path(__file__).parents[1]
    dvc = yaml.safe_load((root / "dvc.yaml").read_text())
    data = yaml.safe_load((root / "params.yaml").read_text())
    missing = []
    for name, stage in dvc["stages"].items():
        for key in stage.get("params", []):
            assert isinstance(key, str), (name, key)
            node = data
            for part in key.split("."):
                if not isinstance(node, dict) or part not in node:
                    missing.append(f"{name}: {key}")
                    break
                node = node[part]
    assert not missing, missing
