import numpy as np
import pytest

from satavoid.env.core import no_action_collides
from satavoid.scenario.blueprint import SCHEMA_VERSION, Blueprint, BlueprintError
from satavoid.scenario.generator import ScenarioGenerator, Stage
from satavoid.scenario.store import build_all, load_split
from tests.conftest import make_params


@pytest.fixture(scope="module")
def params():
    return make_params()


def test_episode_depends_only_on_seed_and_index(params):
    gen = ScenarioGenerator(params)
    a = gen.build_split("eval", 5)
    b = [gen.draw(params.scenario.eval.seed, i, split="eval") for i in (4, 2)]
    assert a[4].equals(b[0]) and a[2].equals(b[1])
    more = make_params({"scenario": {"eval": {"seed": 3003, "episodes": 2000}}})
    assert ScenarioGenerator(more).build_split("eval", 3)[1].equals(a[1])


def test_splits_use_disjoint_streams(params):
    gen = ScenarioGenerator(params)
    tr, va, ev = (gen.build_split(s, 3) for s in ("train", "validation", "eval"))
    starts = {tuple(bp.agent_r_m) for bp in tr + va + ev}
    assert len(starts) == 9


def test_json_round_trip_is_exact(params):
    bp = ScenarioGenerator(params).draw(params.scenario.eval.seed, 0, split="eval")
    back = Blueprint.from_json(bp.to_json())
    assert back.equals(bp)
    assert back.blueprint_id == "eval-00000"


def test_schema_version_mismatch_is_an_error(params):
    rec = ScenarioGenerator(params).draw(1, 0).to_record()
    rec["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(BlueprintError, match="schema version"):
        Blueprint.from_record(rec)


def test_no_action_collides_in_every_collision_course_blueprint(params):
    bps = ScenarioGenerator(params).build_split("eval", 200)
    course = [bp for bp in bps if bp.collision_course]
    assert len(course) == 200  # paper test scenario: collision probability 1.0
    hit = no_action_collides(params, course)
    assert hit.all(), f"{(~hit).sum()} collision-course blueprints did not collide"
    speeds = np.concatenate([bp.threat_rel_speed_mps for bp in course])
    assert speeds.min() >= 10 and speeds.max() <= 1500 and speeds.max() > 500


def test_collision_guarantee_redraws_non_colliding_episodes():
    loose = make_params({"scenario": {"collision": {"probability": 0.3}}})
    bps = ScenarioGenerator(loose).build_split("eval", 40)
    hit = no_action_collides(loose, bps)
    assert 0 < hit.sum() < len(bps)  # without the guarantee some episodes are safe
    strict = make_params({"scenario": {"collision": {"probability": 0.3, "guarantee": True}}})
    sbps = ScenarioGenerator(strict).build_split("eval", 40)
    assert no_action_collides(strict, sbps).all()
    # episodes that collided anyway are kept unchanged (attempt 0)
    for bp, sbp, h in zip(bps, sbps, hit):
        if h:
            assert bp.equals(sbp)


def test_stage_overrides_radius_and_probability(params):
    gen = ScenarioGenerator(params)
    st = Stage(name="basic", collision_probability=0.0, debris_radius_m=25.0)
    bps = [gen.draw((1001, 0), i, stage=st) for i in range(10)]
    assert all(bp.debris_radius_m == 25.0 and not bp.collision_course for bp in bps)
    assert all(bp.stage == "basic" for bp in bps)


def test_build_all_is_byte_deterministic(tmp_path):
    p = make_params({"scenario": {"train": {"seed": 1, "episodes": 4},
                                  "validation": {"seed": 2, "episodes": 3},
                                  "eval": {"seed": 3, "episodes": 5}}})
    m1 = build_all(p, tmp_path / "a", progress=False)
    m2 = build_all(p, tmp_path / "b", progress=False)
    assert m1 == m2
    for s in ("train", "validation", "eval"):
        assert (tmp_path / "a" / f"{s}.parquet").read_bytes() == \
            (tmp_path / "b" / f"{s}.parquet").read_bytes()
    back = load_split(p, "eval", tmp_path / "a")
    fresh = ScenarioGenerator(p).build_split("eval")
    assert all(x.equals(y) for x, y in zip(back, fresh))
