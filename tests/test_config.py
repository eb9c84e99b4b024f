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


def test_a_knob_added_off_is_out_of_the_hash_until_set():
    """operational.learned.<algo>.last_chance_log10 and .last_chance_cost came after runs
    were recorded: off (None) they leave the params hash as it was without them; set, each
    changes the hash, per algorithm; every other None knob still counts."""
    import hashlib
    import json

    p = Params()
    dump = p.model_dump(mode="json")
    for algo in ("ppo", "dqn"):
        for knob in ("last_chance_log10", "last_chance_cost"):
            assert dump["operational"]["learned"][algo].pop(knob) is None
    assert p.hash() == hashlib.sha256(json.dumps(dump, sort_keys=True).encode()).hexdigest()[:16]
    hashes = {p.hash()}
    for algo in ("ppo", "dqn"):
        q = parse_params({"operational": {"learned": {algo: {"last_chance_log10": -4.3}}}})
        hashes.add(q.hash())
        q = parse_params({"operational": {"learned": {algo: {"last_chance_log10": -4.3,
                                                             "last_chance_cost": 1.0}}}})
        hashes.add(q.hash())
    assert len(hashes) == 5
    assert p.training.env_seed is None  # a None knob without the marker stays in the hash
    assert "env_seed" in json.loads(json.dumps(dump))["training"]
    assert parse_params({"training": {"env_seed": 7}}).hash() != p.hash()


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


# --------------------------------------------------------------------------- issue 14, item 4
def _write(tmp_path, text, name="params.yaml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def _set(data: dict, key: str, value) -> dict:
    """A deep copy of `data` with the dotted `key` set to `value` (a.b.1 indexes a list)."""
    import copy

    out = copy.deepcopy(data)
    node = out
    *parents, last = key.split(".")
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out


def _leaves(obj, prefix=""):
    """(dotted key, value) of every scalar leaf, list elements included (a.b.0)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{prefix}.{i}")
    else:
        yield prefix, obj


# TleConfig fields that still use a plain float / bool (pending their owner's change to
# satavoid.config.Float / Bool): strict xfail, so the mark goes once they are strict
_TLE_PENDING: set[str] = set()


def _cases(kind, bad_values):
    """(key, bad) for every leaf of type `kind`; a pending TleConfig key is a strict xfail
    where its plain type takes the value (False is no float in (0, 1]: rejected anyway)."""
    out = []
    for k, v in _leaves(_DEFAULTS):
        if type(v) is not kind:
            continue
        for bad in bad_values:
            if k in _TLE_PENDING and bad is not False:
                out.append(pytest.param(k, bad, marks=pytest.mark.xfail(
                    strict=True, reason="TleConfig: plain float/bool, use Float/Bool")))
            else:
                out.append((k, bad))
    return out


_DEFAULTS = Params().model_dump(mode="json")
_FLOAT_KEYS = [k for k, v in _leaves(_DEFAULTS) if type(v) is float]
_INT_KEYS = [k for k, v in _leaves(_DEFAULTS) if type(v) is int] + [
    "training.env_seed", "evaluation.episodes", "training.dqn.max_episode_steps"]  # null now
_BOOL_KEYS = [k for k, v in _leaves(_DEFAULTS) if type(v) is bool]


# 1. an empty params file is an error, and the code's defaults are params.yaml's
@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n# and another\n", "---\n"])
def test_empty_params_file_is_an_error_naming_the_file(tmp_path, text):
    f = _write(tmp_path, text)
    with pytest.raises(ConfigError, match="params file is empty") as err:
        load_params(f)
    assert str(f) in str(err.value)


@pytest.mark.parametrize("text", ["- physics\n- env\n", "42\n", "just a string\n"])
def test_non_mapping_params_file_is_an_error_naming_the_file(tmp_path, text):
    f = _write(tmp_path, text)
    with pytest.raises(ConfigError, match="top level must be a mapping") as err:
        load_params(f)
    assert str(f) in str(err.value)


def test_parse_params_of_nothing_is_an_error():
    with pytest.raises(ConfigError, match="empty"):
        parse_params(None, "somewhere.yaml")


def test_code_defaults_equal_the_committed_params_yaml():
    """One source of truth: the schema's defaults are params.yaml's values, every key."""
    code = dict(_leaves(Params().model_dump(mode="json")))
    repo = dict(_leaves(load_params(DEFAULT_PARAMS).model_dump(mode="json")))
    differ = {k: (code.get(k), repo.get(k)) for k in code.keys() | repo.keys()
              if code.get(k) != repo.get(k)}
    assert not differ, f"code default != params.yaml (code, yaml): {differ}"
    assert Params().model_dump() == load_params(DEFAULT_PARAMS).model_dump()
    assert Params().hash() == load_params(DEFAULT_PARAMS).hash()


# 2. every float is finite
def test_schema_has_the_expected_float_int_bool_leaves():
    # guards the generic tests below against walking nothing
    for key in ("physics.max_thrust_mps2", "controllers.rule_based.alpha_d",
                "training.ppo.log_std_init", "scenario.slot_longitude_deg.0",
                "scenario.collision.miss_fraction.1", "reward.train.survival"):
        assert key in _FLOAT_KEYS
    assert {"env.max_steps", "seed", "training.ppo.n_steps", "scenario.n_debris.1",
            "training.curriculum.0.steps"} <= set(_INT_KEYS)
    assert {"physics.j2", "evaluation.telemetry", "tle.offline"} <= set(_BOOL_KEYS)


@pytest.mark.parametrize("bad", [float("inf"), float("-inf"), float("nan"), "inf", "nan",
                                 "-Infinity"])
@pytest.mark.parametrize("key", _FLOAT_KEYS)
def test_every_float_must_be_finite(key, bad):
    with pytest.raises(ConfigError) as err:
        parse_params(_set(_DEFAULTS, key, bad))
    assert key in str(err.value)


@pytest.mark.parametrize("text, key", [
    ("physics:\n  max_thrust_mps2: .inf\n", "physics.max_thrust_mps2"),
    ("controllers:\n  rule_based:\n    alpha_d: .nan\n", "controllers.rule_based.alpha_d"),
    ("training:\n  ppo:\n    log_std_init: -.inf\n", "training.ppo.log_std_init"),
    ("scenario:\n  slot_longitude_deg: [-.inf, 10.0]\n", "scenario.slot_longitude_deg.0"),
    ("training:\n  ppo:\n    learning_rate: 'inf'\n", "training.ppo.learning_rate"),
])
def test_yaml_inf_and_nan_are_rejected_at_load(tmp_path, text, key):
    with pytest.raises(ConfigError) as err:
        load_params(_write(tmp_path, text))
    assert key in str(err.value)


# 3. no bool for numbers, no string for numbers or bools, no fractional ints
@pytest.mark.parametrize("bad", [True, False, "10", 10.5])
@pytest.mark.parametrize("key", _INT_KEYS)
def test_int_fields_take_integers_only(key, bad):
    with pytest.raises(ConfigError) as err:
        parse_params(_set(_DEFAULTS, key, bad))
    assert key in str(err.value)


@pytest.mark.parametrize("key, bad", _cases(float, [True, False, "0.5"]))
def test_float_fields_take_no_bool_or_string(key, bad):
    with pytest.raises(ConfigError) as err:
        parse_params(_set(_DEFAULTS, key, bad))
    assert key in str(err.value)


@pytest.mark.parametrize("key, bad", _cases(bool, ["yes", "true", "no", 1, 0]))
def test_bool_fields_take_booleans_only(key, bad):
    with pytest.raises(ConfigError) as err:
        parse_params(_set(_DEFAULTS, key, bad))
    assert key in str(err.value)


def test_max_steps_true_is_not_one(tmp_path):
    with pytest.raises(ConfigError, match="env.max_steps"):
        load_params(_write(tmp_path, "env:\n  max_steps: true\n"))
    with pytest.raises(ConfigError, match="physics.j2"):
        load_params(_write(tmp_path, "physics:\n  j2: 'yes'\n"))


def test_yaml_ints_stay_valid_for_floats_and_whole_floats_for_ints(tmp_path):
    p = load_params(_write(tmp_path, "physics:\n  max_thrust_mps2: 1\n  isp_s: 300\n"
                                     "env:\n  max_steps: 500.0\n"))
    assert p.physics.max_thrust_mps2 == 1.0 and type(p.physics.max_thrust_mps2) is float
    assert p.env.max_steps == 500 and type(p.env.max_steps) is int
    assert parse_params({"scenario": {"slot_longitude_deg": [-10, 10]}}).scenario \
        .slot_longitude_deg == (-10.0, 10.0)
    # exponent notation without a dot / exponent sign: a number in YAML 1.2, a string to
    # PyYAML; taken as the number it is (but "10", "0.5", "inf" strings are not)
    p = load_params(_write(tmp_path, "training:\n  ppo:\n    learning_rate: 3e-4\n"
                                     "    total_timesteps: 1e6\n    n_steps: 2.048e+3\n"))
    assert p.training.ppo.learning_rate == 3e-4 and p.training.ppo.total_timesteps == 10**6
    assert type(p.training.ppo.total_timesteps) is int and p.training.ppo.n_steps == 2048
    with pytest.raises(ConfigError, match="training.ppo.n_steps"):
        parse_params({"training": {"ppo": {"n_steps": "2.5e0"}}})


# 4. epochs are ISO-8601 UTC date-times the builtin ephemeris covers
@pytest.mark.parametrize("value", ["tomorrow", "2024-13-01T00:00:00", "2024-12-03T25:00:00",
                                   "2024-12-03T00:00:00+02:00", "", "03/12/2024"])
def test_scenario_epoch_must_be_an_iso_utc_date_time(value):
    with pytest.raises(ConfigError, match="scenario.epoch_utc"):
        parse_params({"scenario": {"epoch_utc": value}})


@pytest.mark.parametrize("value", ["1900-01-01T00:00:00", "2150-06-01T00:00:00",
                                   "1949-12-31T23:59:59"])
def test_scenario_epoch_must_be_in_the_ephemeris_range(value):
    with pytest.raises(ConfigError, match="scenario.epoch_utc") as err:
        parse_params({"scenario": {"epoch_utc": value}})
    assert "1950" in str(err.value) and "2100" in str(err.value)


def test_scenario_epoch_plus_spread_must_stay_in_range():
    with pytest.raises(ConfigError, match="scenario.epoch_spread_days"):
        parse_params({"scenario": {"epoch_utc": "2099-06-01T00:00:00"}})  # + 365 days
    p = parse_params({"scenario": {"epoch_utc": "2099-06-01T00:00:00", "epoch_spread_days": 30}})
    assert p.scenario.epoch_utc == "2099-06-01T00:00:00"


@pytest.mark.parametrize("value", ["2024-12-03T00:00:00Z", "2024-12-03T00:00:00+00:00",
                                   "2024-12-03 06:30:00", "1950-01-01T00:00:00"])
def test_utc_epochs_are_accepted(value):
    assert parse_params({"scenario": {"epoch_utc": value}}).scenario.epoch_utc == value


def test_unquoted_yaml_timestamp_is_explained(tmp_path):
    with pytest.raises(ConfigError, match="must be a quoted string") as err:
        load_params(_write(tmp_path, "scenario:\n  epoch_utc: 2024-12-03T00:00:00\n"))
    assert "scenario.epoch_utc" in str(err.value)


def test_one_epoch_validator_for_scenario_and_tle():
    from satavoid.config import check_utc_epoch

    assert check_utc_epoch("2024-12-03T00:00:00") == "2024-12-03T00:00:00"
    with pytest.raises(ValueError, match="ISO-8601"):
        check_utc_epoch("tomorrow")
    with pytest.raises(ConfigError, match="scenario.epoch_utc"):
        parse_params({"scenario": {"epoch_utc": "tomorrow"}})


def test_tle_synthetic_epoch_uses_the_same_validator():
    # an offset epoch and one out of the ephemeris range, which the inline check takes
    for value in ("2024-12-03T00:00:00+05:00", "1900-01-01T00:00:00"):
        with pytest.raises(ConfigError, match="tle.synthetic_epoch_utc"):
            parse_params({"tle": {"synthetic_epoch_utc": value}})


# 5. the ephemeris is builtin or a local SPK kernel
def _kernel(path, header=b"DAF/SPK "):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + b"\0" * 1016)
    return path


@pytest.mark.parametrize("value", ["de440s", "DE432S", "jpl", "Builtin", "",
                                   "https://naif.jpl.nasa.gov/pub/naif/de440s.bsp",
                                   "/no/such/dir/de440s.bsp"])
def test_ephemeris_is_builtin_or_a_local_spk_file(value):
    with pytest.raises(ConfigError, match="physics.ephemeris") as err:
        parse_params({"physics": {"ephemeris": value}})
    assert "builtin" in str(err.value) and ".bsp" in str(err.value)


def test_ephemeris_kernel_file_is_checked(tmp_path):
    good = _kernel(tmp_path / "kernels" / "my_de440s.bsp")
    assert parse_params({"physics": {"ephemeris": str(good)}}).physics.ephemeris == str(good)
    with pytest.raises(ConfigError, match="physics.ephemeris"):
        parse_params({"physics": {"ephemeris": str(_kernel(tmp_path / "x.bsp", b"%PDF-1.4"))}})
    with pytest.raises(ConfigError, match="physics.ephemeris"):
        parse_params({"physics": {"ephemeris": str(_kernel(tmp_path / "k.txt"))}})
    with pytest.raises(ConfigError, match="physics.ephemeris"):
        parse_params({"physics": {"ephemeris": str(tmp_path)}})  # a folder
    # relative paths resolve against the params file's folder, at load and at use
    f = _write(tmp_path, "physics:\n  ephemeris: kernels/my_de440s.bsp\n")
    p = load_params(f)
    assert p.physics.ephemeris == "kernels/my_de440s.bsp" and p.ephemeris() == str(good)
    assert Params().ephemeris() == "builtin"
    with pytest.raises(ConfigError, match="does not exist"):
        parse_params({"physics": {"ephemeris": "kernels/my_de440s.bsp"}})  # from the cwd
    # astropy reads a name starting de<3 digits> as a kernel to download, not as a file
    _kernel(tmp_path / "de440s.bsp")
    with pytest.raises(ConfigError, match="kernel name to download"):
        load_params(_write(tmp_path, "physics:\n  ephemeris: de440s.bsp\n"))
    assert load_params(_write(tmp_path, "physics:\n  ephemeris: ./de440s.bsp\n"))


# 6. duplicate YAML keys and syntax errors
def test_duplicate_yaml_keys_are_rejected_with_key_file_and_line(tmp_path):
    f = _write(tmp_path, "env:\n  max_steps: 500\n  obs_debris: 100\n  max_steps: 600\n")
    with pytest.raises(ConfigError, match="duplicate key 'max_steps'") as err:
        load_params(f)
    msg = str(err.value)
    assert "env.max_steps" in msg and str(f) in msg and ":4" in msg and "line 2" in msg
    f = _write(tmp_path, "seed: 1\nphysics: {j2: true}\nseed: 2\n")
    with pytest.raises(ConfigError, match="duplicate key 'seed'"):
        load_params(f)


def test_duplicate_keys_in_nested_lists_are_found(tmp_path):
    text = ("training:\n  curriculum:\n  - name: a\n    steps: 10\n    steps: 20\n"
            "    collision_probability: 0.5\n    debris_radius_m: 5.0\n")
    with pytest.raises(ConfigError, match=r"training\.curriculum\.0\.steps"):
        load_params(_write(tmp_path, text))


def test_yaml_syntax_error_is_a_config_error_with_position(tmp_path):
    f = _write(tmp_path, "env:\n  max_steps: 500\n  obs_debris: [1, 2\nseed: 3\n")
    with pytest.raises(ConfigError, match="YAML syntax error") as err:
        load_params(f)
    msg = str(err.value)
    assert str(f) in msg and "line" in msg and "column" in msg
    f = _write(tmp_path, "env:\n\tmax_steps: 500\n")  # a tab
    with pytest.raises(ConfigError, match="line 2"):
        load_params(f)


# 7. repeated controllers and curriculum stage names
def test_duplicate_controllers_are_rejected():
    with pytest.raises(ConfigError, match="evaluation.controllers") as err:
        parse_params({"evaluation": {"controllers": ["ppo", "no_action", "ppo"]}})
    assert "'ppo'" in str(err.value)


def test_duplicate_curriculum_stage_names_are_rejected():
    stage = {"steps": 100, "collision_probability": 0.5, "debris_radius_m": 10.0}
    with pytest.raises(ConfigError, match="training.curriculum") as err:
        parse_params({"training": {"curriculum": [{"name": "a", **stage}, {"name": "b", **stage},
                                                  {"name": "a", **stage}]}})
    assert "'a'" in str(err.value)


# 8. threats must arrive inside the episode, and inside a training episode
def test_threat_tca_must_be_inside_the_episode():
    # ttc_steps (18, 22): the threat's closest approach is inside control step k <= 22
    with pytest.raises(ConfigError, match="scenario.collision.ttc_steps") as err:
        parse_params({"env": {"max_steps": 22}})
    assert "env.max_steps" in str(err.value)
    with pytest.raises(ConfigError, match="scenario.collision.ttc_steps"):
        parse_params({"env": {"max_steps": 60}, "scenario": {"collision": {"ttc_steps": [5, 80]}}})
    assert parse_params({"env": {"max_steps": 23}}).env.max_steps == 23


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_threat_tca_must_be_inside_a_training_episode(algo):
    # the default stages warn 4-22 steps ahead: their own ttc_steps are checked
    with pytest.raises(ConfigError, match=r"training.curriculum.0.ttc_steps") as err:
        parse_params({"training": {algo: {"max_episode_steps": 20}}})
    assert f"training.{algo}.max_episode_steps" in str(err.value)
    # stages without their own: the scenario's
    plain = [{"name": n, "steps": 100_000, "collision_probability": 1.0,
              "debris_radius_m": 50.0} for n in ("a", "b")]
    with pytest.raises(ConfigError, match="scenario.collision.ttc_steps") as err:
        parse_params({"training": {algo: {"max_episode_steps": 20}, "curriculum": plain}})
    assert f"training.{algo}.max_episode_steps" in str(err.value)
    ok = parse_params({"training": {algo: {"max_episode_steps": 23}}})
    assert ok.training_episode_steps(algo) == 23


# 9. other cross-checks
@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_curriculum_stages_must_start_within_the_budget(algo):
    # the default stages start at 0, 250k and 600k
    with pytest.raises(ConfigError, match="training.curriculum") as err:
        parse_params({"training": {algo: {"total_timesteps": 600_000}}})
    assert f"training.{algo}.total_timesteps" in str(err.value) and "advanced" in str(err.value)
    # shorter stages than the budget are fine (the last stage runs on), so is a cut last stage
    assert parse_params({"training": {algo: {"total_timesteps": 600_001}}})
    assert parse_params({"training": {algo: {"total_timesteps": 5_000_000}}})
    assert parse_params({"training": {"curriculum": [], algo: {"total_timesteps": 20_000}}})


def test_ppo_batch_must_fit_the_rollout():
    with pytest.raises(ConfigError, match="training.ppo.batch_size") as err:
        parse_params({"training": {"ppo": {"n_steps": 64, "n_envs": 2, "batch_size": 256}}})
    assert "n_steps * n_envs" in str(err.value)
    with pytest.raises(ConfigError, match="training.ppo.batch_size"):
        parse_params({"training": {"ppo": {"batch_size": 1}}})
    assert parse_params({"training": {"ppo": {"n_steps": 64, "n_envs": 2, "batch_size": 128}}})


def test_dqn_must_start_learning_within_the_budget():
    with pytest.raises(ConfigError, match="training.dqn.learning_starts"):
        parse_params({"training": {"dqn": {"learning_starts": 1_000_000}}})


def test_evaluation_episodes_must_fit_the_eval_split():
    with pytest.raises(ConfigError, match="evaluation.episodes") as err:
        parse_params({"evaluation": {"episodes": 1001}})
    assert "scenario.eval.episodes" in str(err.value)
    assert parse_params({"evaluation": {"episodes": 1000}}).evaluation.episodes == 1000


def test_threat_count_must_fit_the_debris_count():
    with pytest.raises(ConfigError, match="scenario.collision.n_threats") as err:
        parse_params({"scenario": {"n_debris": [2, 10],
                                   "collision": {"n_threats": [1, 3]}}})
    assert "scenario.n_debris" in str(err.value)


def test_smoke_profile_merged_into_params_yaml_validates():
    import importlib.util

    root = DEFAULT_PARAMS.parent
    spec = importlib.util.spec_from_file_location("apply_profile",
                                                  root / "pipeline" / "apply_profile.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    base = yaml.safe_load(DEFAULT_PARAMS.read_text())
    smoke = yaml.safe_load((root / "params-smoke.yaml").read_text())
    p = parse_params(mod.merge(base, smoke), "params.yaml + params-smoke.yaml")
    assert p.env.max_steps == 60 and p.training.ppo.total_timesteps == 3072
