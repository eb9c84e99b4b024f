"""Robustness suite of the paper profile (issue 18 part 3): the variants' validation, what
they do to the generated blueprints, the acceptance check, and the stage's outputs
(byte-identical over two runs, finite)."""

from __future__ import annotations

import copy
import json
import math
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
import yaml

from satavoid.cli import main, merge
from satavoid.config import DEFAULT_PARAMS, ConfigError, Params, load_params, parse_params
from satavoid.evaluation import robustness as R

ROOT = Path(__file__).resolve().parents[1]
CLASSICAL = ["rule_based", "impulsive", "no_action", "optimal"]


def _smoke_dict(**robustness) -> dict:
    """params.yaml + params-smoke.yaml (as CI merges them), robustness keys on top."""
    base = yaml.safe_load((ROOT / "params.yaml").read_text())
    data = merge(base, yaml.safe_load((ROOT / "params-smoke.yaml").read_text()))
    return merge(data, {"robustness": robustness}) if robustness else data


@pytest.fixture(scope="module")
def smoke() -> Params:
    return parse_params(_smoke_dict(), "params.yaml + params-smoke.yaml")


def _variants(**variants) -> dict:
    return {"robustness": {"variants": variants}}


# --------------------------------------------------------------------------- config
def test_code_defaults_are_params_yaml_and_every_default_variant_is_valid(smoke):
    paper = load_params(DEFAULT_PARAMS)
    assert Params().robustness.model_dump() == paper.robustness.model_dump()
    packaged = ROOT / "src" / "satavoid" / "defaults" / "params.yaml"
    assert packaged.read_text() == (ROOT / "params.yaml").read_text()
    rb = paper.robustness
    assert list(rb.variants) == [
        "nominal",
        "short_warning",
        "long_warning",
        "two_three_threats",
        "fast_debris",
        "crowded",
        "other_epoch_slot",
    ]
    for params in (paper, smoke):
        vps = R.check_variants(params)  # the checks against the base scenario and env
        seeds = [params.robustness.variant_seed(n) for n in vps]
        splits = {getattr(params.scenario, s).seed for s in ("train", "validation", "eval")}
        assert len(set(seeds)) == len(seeds) and not set(seeds) & splits
        assert seeds == list(range(rb.seed, rb.seed + len(seeds)))
    # the trained distribution is what the variants differ from
    paper_vps = R.check_variants(paper)
    assert paper_vps["nominal"].scenario == paper.scenario
    assert paper_vps["short_warning"].scenario.collision.ttc_steps == (6, 9)
    assert paper_vps["long_warning"].scenario.collision.ttc_steps == (60, 90)
    assert paper_vps["fast_debris"].scenario.relative_speed_mps == (1500.0, 3000.0)
    assert (
        paper_vps["fast_debris"].scenario.relative_speed_mps[0]
        >= paper.scenario.relative_speed_mps[1]
    )
    assert paper_vps["crowded"].scenario.n_debris == (80, 100)
    assert R.check_variants(smoke)["long_warning"].scenario.collision.ttc_steps == (40, 55)


def test_dotted_and_nested_overrides_are_the_same_variant():
    dotted = parse_params(
        _variants(
            v={"overrides": {"scenario.collision.n_threats": [2, 3], "scenario.n_debris": [10, 20]}}
        )
    )
    nested = parse_params(
        _variants(
            v={
                "overrides": {
                    "scenario": {"collision": {"n_threats": [2, 3]}, "n_debris": [10, 20]}
                }
            }
        )
    )
    mixed = parse_params(
        _variants(
            v={
                "overrides": {
                    "scenario.collision": {"n_threats": [2, 3]},
                    "scenario": {"n_debris": [10, 20]},
                }
            }
        )
    )
    assert dotted.robustness == nested.robustness == mixed.robustness
    assert R.overrides_flat(dotted.robustness.variants["v"].overrides) == {
        "scenario.collision.n_threats": [2, 3],
        "scenario.n_debris": [10, 20],
    }


BAD_OVERRIDES = [
    (
        {"scenario.relative_speed_mps": [3000.0, 1500.0]},
        "robustness.variants.fast_debris.overrides.scenario.relative_speed_mps",
        "exceeds",
    ),
    (
        {"scenario.relative_speed_mps": [-5.0, 10.0]},
        "robustness.variants.fast_debris.overrides.scenario.relative_speed_mps.0",
        "greater",
    ),
    (
        {"scenario.relative_speed_mps": [1500.0]},
        "robustness.variants.fast_debris.overrides.scenario.relative_speed_mps.1",
        "Field required",
    ),
    (
        {"scenario.relative_speed": [1.0, 2.0]},
        "robustness.variants.fast_debris.overrides.scenario.relative_speed",
        "unknown key",
    ),
    (
        {"scenario.collision.ttc_step": [1, 2]},
        "robustness.variants.fast_debris.overrides.scenario.collision.ttc_step",
        "unknown key",
    ),
    (
        {"scenario.collision": 3},
        "robustness.variants.fast_debris.overrides.scenario.collision",
        "mapping",
    ),
    ({"env.max_steps": 5}, "robustness.variants.fast_debris.overrides.env", "scenario.*"),
    (
        {"scenario.eval.seed": 1},
        "robustness.variants.fast_debris.overrides.scenario.eval",
        "not overridable",
    ),
    (
        {"scenario.out_dir": "x"},
        "robustness.variants.fast_debris.overrides.scenario.out_dir",
        "not overridable",
    ),
    (
        {"scenario.n_debris": [10, True]},
        "robustness.variants.fast_debris.overrides.scenario.n_debris.1",
        "integer",
    ),
    (
        {"scenario.n_debris": [10, 20.5]},
        "robustness.variants.fast_debris.overrides.scenario.n_debris.1",
        "integer",
    ),
    (
        {"scenario.epoch_utc": "2150-01-01T00:00:00"},
        "robustness.variants.fast_debris.overrides.scenario.epoch_utc",
        "2100",
    ),
    (
        {"scenario.source": "celestrak"},
        "robustness.variants.fast_debris.overrides.scenario.source",
        "synthetic",
    ),
    (
        {"scenario.n_debris": [10, 20], "scenario": {"n_debris": [10, 30]}},
        "robustness.variants.fast_debris.overrides.scenario.n_debris",
        "given twice",
    ),
    (
        {"scenario..n_debris": [10, 20]},
        "robustness.variants.fast_debris.overrides.scenario..n_debris",
        "dotted key",
    ),
]


@pytest.mark.parametrize("overrides, key, words", BAD_OVERRIDES)
def test_bad_overrides_are_errors_naming_the_key(overrides, key, words):
    with pytest.raises(ConfigError) as err:
        parse_params(_variants(fast_debris={"overrides": overrides}))
    msg = str(err.value)
    assert f"{key}:" in msg, msg
    assert words in msg, msg


@pytest.mark.parametrize(
    "data, key",
    [
        (_variants(**{"Fast-Debris": {}}), "robustness.variants.Fast-Debris"),
        ({"robustness": {"variants": {}}}, "robustness.variants"),
        (_variants(v={"overrides": [1, 2]}), "robustness.variants.v.overrides"),
        (_variants(v={"overide": {}}), "robustness.variants.v.overide"),
        ({"robustness": {"episodes": 0}}, "robustness.episodes"),
        ({"robustness": {"seed": -1}}, "robustness.seed"),
        ({"robustness": {"acceptance_tolerance_pp": -1.0}}, "robustness.acceptance_tolerance_pp"),
        ({"robustness": {"controllers": ["ppo"]}}, "robustness.controllers"),
    ],
)
def test_bad_robustness_keys_are_named(data, key):
    with pytest.raises(ConfigError) as err:
        parse_params(data)
    assert f"{key}:" in str(err.value)


def _leaves(obj, prefix):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, f"{prefix}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{prefix}.{i}")
    else:
        yield prefix, obj


def _set(data: dict, key: str, value) -> dict:
    out = copy.deepcopy(data)
    node = out
    *parents, last = key.split(".")
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node[part]
    node[int(last) if isinstance(node, list) else last] = value
    return out


_DEFAULTS = Params().model_dump(mode="json")
_RB_LEAVES = list(_leaves(_DEFAULTS["robustness"], "robustness"))


def test_the_leaf_walk_reaches_the_overrides():
    keys = dict(_RB_LEAVES)
    assert keys["robustness.variants.short_warning.overrides.scenario.collision.ttc_steps.0"] == 6
    assert keys["robustness.variants.fast_debris.overrides.scenario.relative_speed_mps.1"] == 3000.0


@pytest.mark.parametrize(
    "key, bad",
    [(k, b) for k, v in _RB_LEAVES if type(v) is int for b in (True, "10", 10.5)]
    + [
        (k, b)
        for k, v in _RB_LEAVES
        if type(v) is float
        for b in (False, "0.5", float("inf"), float("nan"))
    ],
)
def test_every_robustness_number_is_strict_and_finite(key, bad):
    """As tests/test_config.py checks every leaf of the schema: the overrides' numbers are
    validated by their scenario field's own type."""
    with pytest.raises(ConfigError) as err:
        parse_params(_set(_DEFAULTS, key, bad))
    assert key in str(err.value)


# --------------------------------------------------------------------------- against the base
def test_overrides_are_checked_against_the_params_own_scenario_and_env():
    smoke_env = {"env": {"max_steps": 60}}
    # TCA inside the episode: long_warning's [60, 90] does not fit 60-step episodes
    p = parse_params(smoke_env)  # loads: the base-dependent checks run at evaluation
    with pytest.raises(ConfigError) as err:
        R.variant_params(p, "long_warning")
    msg = str(err.value)
    assert "robustness.variants.long_warning.overrides.scenario.collision.ttc_steps:" in msg
    assert "env.max_steps (60)" in msg
    with pytest.raises(ConfigError, match="long_warning"):
        R.check_variants(p)
    # threats are part of the episode's objects
    p = parse_params({"scenario": {"n_debris": [2, 10]}})
    with pytest.raises(ConfigError) as err:
        R.variant_params(p, "two_three_threats")
    assert "robustness.variants.two_three_threats.overrides.scenario.collision.n_threats:" in str(
        err.value
    )
    # more objects than scenario.max_debris; a model-wide range rule
    for over, key in (
        ({"scenario.n_debris": [80, 120]}, "n_debris"),
        ({"scenario.collision.miss_fraction": [0.0, 1.0]}, "collision.miss_fraction"),
        ({"scenario.epoch_utc": "2099-12-01T00:00:00"}, "epoch_spread_days"),
    ):
        p = parse_params(_variants(v={"overrides": over}))
        with pytest.raises(ConfigError) as err:
            R.variant_params(p, "v")
        assert f"robustness.variants.v.overrides.scenario.{key}:" in str(err.value)
    # a variant seed equal to a split seed (2999 + 4 = scenario.eval.seed 3003)
    p = parse_params({"robustness": {"seed": 2999}})
    with pytest.raises(ConfigError) as err:
        R.check_variants(p)
    assert "robustness.seed:" in str(err.value) and "scenario.eval" in str(err.value)
    with pytest.raises(ConfigError, match="no variant 'nope'"):
        R.variant_params(Params(), "nope")


def test_a_bad_variant_stops_the_stage_before_any_output(tmp_path, capsys):
    data = _smoke_dict(
        variants={"long_warning": {"overrides": {"scenario.collision.ttc_steps": [50, 70]}}}
    )
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="long_warning.overrides.scenario.collision.ttc_steps"):
        R.run(load_params(f), out_dir=out, progress=False)
    assert not out.exists()
    assert main(["evaluate-robustness", "--params", str(f), "--out", str(out)]) == 2
    assert (
        "robustness.variants.long_warning.overrides.scenario.collision.ttc_steps"
        in capsys.readouterr().err
    )
    assert not out.exists()


# --------------------------------------------------------------------------- blueprints
def test_variants_change_the_generated_blueprints(smoke):
    n = 6
    bp = {v: R.variant_blueprints(smoke, v, n) for v in smoke.robustness.variants}
    dt = smoke.physics.control_interval_s
    for v, bps in bp.items():
        assert [b.split for b in bps] == [v] * n
        assert {b.seed for b in bps} == {smoke.robustness.variant_seed(v)}
    nominal = bp["nominal"]
    assert all(len(b.threat_index) == 1 for b in nominal)  # collision.probability 1
    # two or three collision-course threats, each with its planned encounter
    counts = [len(b.threat_index) for b in bp["two_three_threats"]]
    assert set(counts) <= {2, 3} and len(set(counts)) == 2, counts
    # beyond the trained speeds (10-1500 m/s)
    fast = np.concatenate([b.threat_rel_speed_mps for b in bp["fast_debris"]])
    assert fast.min() >= 1500.0 and fast.max() <= 3000.0
    assert np.concatenate([b.threat_rel_speed_mps for b in nominal]).max() <= 1500.0
    # the encounter inside control step k, k in the variant's ttc_steps
    for v, (lo, hi) in (
        ("nominal", (18, 22)),
        ("short_warning", (6, 9)),
        ("long_warning", (40, 55)),
    ):
        tca = np.concatenate([b.threat_tca_s for b in bp[v]])
        assert tca.min() > (lo - 1) * dt and tca.max() < hi * dt, (v, tca)
    crowded = [b.n_debris for b in bp["crowded"]]
    assert min(crowded) >= 80 and max(crowded) <= 100
    assert max(b.n_debris for b in nominal) <= 15  # the smoke profile's [5, 15]
    t0 = datetime(2027, 6, 1)
    for b in bp["other_epoch_slot"]:
        assert t0 <= datetime.fromisoformat(b.epoch_utc) <= t0 + timedelta(days=30)
        assert 60.0 <= b.slot_longitude_deg <= 90.0
    assert all(datetime.fromisoformat(b.epoch_utc) < datetime(2026, 1, 1) for b in nominal)
    # the same seed gives the same blueprints; another variant's seed other ones
    again = R.variant_blueprints(smoke, "crowded", n)
    for a, b in zip(bp["crowded"], again):
        assert a.epoch_utc == b.epoch_utc
        np.testing.assert_array_equal(a.debris_r_m, b.debris_r_m)
    assert nominal[0].epoch_utc != bp["short_warning"][0].epoch_utc


# --------------------------------------------------------------------------- acceptance
def _m(n: int, collisions: int) -> dict:
    return {"episodes": n, "collisions": collisions, "success_rate": (n - collisions) / n}


@pytest.mark.parametrize(
    "ppo, opt, gap, passed",
    [
        (_m(200, 4), _m(200, 0), 2.0, True),  # exactly the tolerance
        (_m(200, 5), _m(200, 0), 2.5, False),
        (_m(200, 0), _m(200, 3), -1.5, True),  # PPO better than the baseline
        (_m(400, 9), _m(400, 1), 2.0, True),
    ],
)
def test_acceptance_is_ppo_against_optimal_within_the_tolerance(ppo, opt, gap, passed):
    acc = R.acceptance({"ppo": ppo, "optimal": opt}, 2.0)
    assert acc["gap_pp"] == pytest.approx(gap, abs=1e-9)
    assert acc["passed"] is passed


def test_acceptance_without_ppo_or_optimal_is_not_decided():
    acc = R.acceptance({"optimal": _m(10, 0)}, 2.0)
    assert acc["passed"] is None and acc["gap_pp"] is None and "ppo" in acc["note"]


# --------------------------------------------------------------------------- the stage
def _walk_numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _walk_numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _walk_numbers(v)
    elif isinstance(obj, int | float) and not isinstance(obj, bool):
        yield obj


def _files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_outputs_are_byte_identical_over_two_runs_and_finite(tmp_path):
    # ppo / dqn listed without models: skipped (require_models false), as the smoke CI does
    # before training; the classical controllers run
    data = _smoke_dict(episodes=3)
    data["evaluation"] = {
        **data["evaluation"],
        "require_models": False,
        "controllers": ["ppo", "dqn", *CLASSICAL],
    }
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(data, sort_keys=False))
    params = load_params(f)
    out1, out2 = tmp_path / "run1", tmp_path / "run2"
    result = R.run(params, models_dir=tmp_path / "no-models", out_dir=out1, progress=False)
    assert (
        main(
            [
                "evaluate-robustness",
                "--params",
                str(f),
                "--models-dir",
                str(tmp_path / "no-models"),
                "--out",
                str(out2),
                "--no-progress",
            ]
        )
        == 0
    )
    a, b = _files(out1), _files(out2)
    assert sorted(a) == [
        "figures/robustness.png",
        "figures/robustness.svg",
        "metrics.json",
        "table.csv",
        "table.md",
        "table.tex",
    ]
    assert a == b  # byte for byte
    assert len(a["figures/robustness.png"]) > 20_000

    def no_constant(c):
        raise AssertionError(f"metrics.json holds {c}")

    metrics = json.loads(a["metrics.json"], parse_constant=no_constant)
    assert metrics == json.loads(json.dumps(result))
    assert all(math.isfinite(x) for x in _walk_numbers(metrics))
    info = metrics["info"]
    assert info["controllers"] == CLASSICAL
    assert info["skipped_controllers"] == ["ppo", "dqn"]
    assert info["acceptance"]["passed_all"] is None  # no PPO: reported as not decided
    assert list(metrics["variants"]) == list(params.robustness.variants)
    for name, v in metrics["variants"].items():
        assert v["seed"] == params.robustness.variant_seed(name)
        assert list(v["controllers"]) == CLASSICAL
        for m in v["controllers"].values():
            assert m["episodes"] == 3
            for key in ("success_rate", "mission_success_rate", "avg_delta_v_mps"):
                assert m[key] is not None
            lo, hi = m["success_rate_ci95"]
            # (Wilson at 0 successes gives a lower bound of ~6e-17, not 0)
            assert lo - 1e-12 <= m["success_rate"] <= hi + 1e-12
        # no-action really collides, every variant; the optimal baseline never does
        assert v["controllers"]["no_action"]["collisions"] == 3
        assert v["controllers"]["optimal"]["collisions"] == 0
    assert metrics["variants"]["two_three_threats"]["threats_per_episode"][0] >= 2
    assert metrics["variants"]["fast_debris"]["threat_rel_speed_mps"][0] >= 1500.0
    # tables: a row per variant, a column per controller
    md = a["table.md"].decode()
    for name in metrics["variants"]:
        assert f"| {name} |" in md
    assert "Rule-based" in md and "Optimal (min-dv)" in md and "PPO within 2 pp" in md
    csv = a["table.csv"].decode().splitlines()
    assert len(csv) == 1 + len(metrics["variants"])
    assert "optimal_success_rate_ci95_lo" in csv[0] and "acceptance_passed" in csv[0]
    tex = a["table.tex"].decode()
    assert tex.count("\\\\") >= 3 * len(metrics["variants"]) and "\\bottomrule" in tex


def test_chunks_hold_no_more_objects_than_the_evaluate_stages():
    p = Params()
    vps = R.check_variants(p)
    assert R.batch_size(p, vps["nominal"]) == p.evaluation.batch_size == 250
    assert R.batch_size(p, vps["fast_debris"]) == 250
    assert R.batch_size(p, vps["crowded"]) == 100  # 250 episodes x 40 objects / 100
