"""load_split trusts nothing: manifest, file hash, split identity, params, every field."""

import hashlib
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from satavoid.astro import constants as C
from satavoid.scenario.blueprint import Blueprint, BlueprintError, write_parquet
from satavoid.scenario.generator import ScenarioGenerator
from satavoid.scenario.store import build_all, load_split
from tests.conftest import make_params

SPLITS = {"train": {"seed": 1, "episodes": 4}, "validation": {"seed": 2, "episodes": 3},
          "eval": {"seed": 3, "episodes": 5}}
OVERRIDES = {"env": {"max_steps": 40},
             "scenario": {"n_debris": [3, 8], "collision": {"probability": 0.5}, **SPLITS}}
# eval.parquet written by build_all for OVERRIDES before the load checks existed: the checks
# must not change a byte of what the pipeline writes (pyarrow is pinned in requirements.lock)
# per CPU: the floating-point results differ in the last bit between the machine it was
# recorded on and an AMD EPYC one (the same requirements.lock), so each has its bytes
EVAL_SHA256 = {"93dbbec962fca9293f80e8234ec16e3cbc3684f8627be75ad2693a9901535549",
               "820e6b47df19da9dc88e472e157ec6befcbf1f54c060f236e17ee502028c023f"}


@pytest.fixture(scope="module")
def params():
    return make_params(OVERRIDES)


@pytest.fixture(scope="module")
def built(params, tmp_path_factory):
    d = tmp_path_factory.mktemp("good") / "bp"
    build_all(params, d, progress=False)
    return d


@pytest.fixture
def bp_dir(built, tmp_path):
    """A private copy of the good set, free to tamper with."""
    d = tmp_path / "bp"
    shutil.copytree(built, d)
    return d


def _manifest(d):
    return json.loads((d / "manifest.json").read_text())


def _edit_manifest(d, fn):
    m = _manifest(d)
    fn(m)
    (d / "manifest.json").write_text(json.dumps(m, indent=2) + "\n")


def _reseal(d, split):
    """Make the manifest's sha256 agree with the file again (the hash check bypassed)."""
    sha = hashlib.sha256((d / f"{split}.parquet").read_bytes()).hexdigest()
    _edit_manifest(d, lambda m: m["splits"][split].update(sha256=sha))


def _good(params, d, split="eval"):
    return load_split(params, split, d)


# ---------------------------------------------------------------------- good sets
def test_good_set_loads_identically_and_build_bytes_are_unchanged(params, built):
    assert hashlib.sha256((built / "eval.parquet").read_bytes()).hexdigest() in EVAL_SHA256
    for split in SPLITS:
        back = load_split(params, split, built)
        fresh = ScenarioGenerator(params).build_split(split)
        assert len(back) == len(fresh) == SPLITS[split]["episodes"]
        assert all(x.equals(y) for x, y in zip(back, fresh))
        rows = pq.read_table(built / f"{split}.parquet").to_pylist()
        assert all(b.equals(Blueprint.from_record(r)) for b, r in zip(back, rows))


def test_limit_reads_the_first_n_but_checks_the_whole_file(params, bp_dir):
    full = load_split(params, "eval", bp_dir)
    two = load_split(params, "eval", bp_dir, limit=2)
    assert len(two) == 2 and all(a.equals(b) for a, b in zip(two, full[:2]))
    assert len(load_split(params, "eval", bp_dir, limit=99)) == 5
    raw = bytearray((bp_dir / "eval.parquet").read_bytes())
    raw[-100] ^= 0x01  # a flip far behind the first rows
    (bp_dir / "eval.parquet").write_bytes(bytes(raw))
    with pytest.raises(BlueprintError, match="sha256"):
        load_split(params, "eval", bp_dir, limit=1)


def test_relative_paths_resolve_against_the_params_root(params, tmp_path, monkeypatch):
    root = tmp_path / "project"
    rooted = params.with_root(root)
    elsewhere = tmp_path / "elsewhere"  # the working directory: nothing may land here
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    build_all(rooted, rooted.scenario.out_dir, progress=False)  # relative: root/data/...
    assert (root / params.scenario.out_dir / "manifest.json").exists()
    assert len(load_split(rooted, "eval")) == 5
    assert len(load_split(rooted, "eval", params.scenario.out_dir, limit=1)) == 1
    assert not (elsewhere / "data").exists()


# ---------------------------------------------------------------------- manifest / file
def test_train_copied_over_eval_is_caught(params, bp_dir):
    shutil.copyfile(bp_dir / "train.parquet", bp_dir / "eval.parquet")
    with pytest.raises(BlueprintError, match=r"eval\.parquet.*sha256"):
        load_split(params, "eval", bp_dir)
    _reseal(bp_dir, "eval")  # even with the hash made to agree, the rows say "train"
    with pytest.raises(BlueprintError, match=r"eval\.parquet.*split 'train'.*expected 'eval'"):
        load_split(params, "eval", bp_dir)


def test_rows_of_another_seed_are_caught(params, bp_dir):
    other = make_params({**OVERRIDES, "scenario": {**OVERRIDES["scenario"],
                                                   "eval": {"seed": 77, "episodes": 5}}})
    write_parquet(ScenarioGenerator(other).build_split("eval"), bp_dir / "eval.parquet")
    _reseal(bp_dir, "eval")
    with pytest.raises(BlueprintError, match="seed 77.*expected 3"):
        load_split(params, "eval", bp_dir)


def test_one_flipped_byte_is_caught(params, bp_dir):
    raw = bytearray((bp_dir / "eval.parquet").read_bytes())
    raw[len(raw) // 2] ^= 0x10
    (bp_dir / "eval.parquet").write_bytes(bytes(raw))
    with pytest.raises(BlueprintError, match=r"eval\.parquet.*sha256.*manifest"):
        load_split(params, "eval", bp_dir)


def test_episode_count_mismatch_is_caught(params, bp_dir):
    write_parquet(_good(params, bp_dir)[:4], bp_dir / "eval.parquet")
    _reseal(bp_dir, "eval")
    with pytest.raises(BlueprintError, match="4 episodes.*manifest.*5"):
        load_split(params, "eval", bp_dir)


def test_collision_course_count_mismatch_is_caught(params, bp_dir):
    _edit_manifest(bp_dir, lambda m: m["splits"]["eval"].update(collision_course=5))
    with pytest.raises(BlueprintError, match="collision_course"):
        load_split(params, "eval", bp_dir)


def test_missing_split_is_caught(params, bp_dir):
    _edit_manifest(bp_dir, lambda m: m["splits"].pop("validation"))
    with pytest.raises(BlueprintError, match="no split 'validation'"):
        load_split(params, "validation", bp_dir)
    with pytest.raises(BlueprintError, match="no split 'test'"):
        load_split(params, "test", bp_dir)
    assert len(load_split(params, "eval", bp_dir)) == 5


def test_params_hash_mismatch_is_caught(params, bp_dir):
    hotter = make_params({**OVERRIDES, "physics": {"max_thrust_mps2": 0.3}})
    with pytest.raises(BlueprintError, match=r"other params.*dvc repro build_blueprints"):
        load_split(hotter, "eval", bp_dir)
    # an unrelated knob (not a blueprint param) does not matter
    assert len(load_split(make_params({**OVERRIDES, "reward": {"safety_buffer_m": 9.0}}),
                          "eval", bp_dir)) == 5


def test_manifest_problems_are_blueprint_errors(params, bp_dir):
    _edit_manifest(bp_dir, lambda m: m["splits"]["eval"].update(file="../eval.parquet"))
    with pytest.raises(BlueprintError, match="file"):
        load_split(params, "eval", bp_dir)
    (bp_dir / "manifest.json").write_text("{not json")
    with pytest.raises(BlueprintError, match=r"manifest\.json"):
        load_split(params, "eval", bp_dir)


# ---------------------------------------------------------------------- Parquet decoding
def test_undecodable_file_is_a_blueprint_error(params, bp_dir):
    raw = (bp_dir / "eval.parquet").read_bytes()
    (bp_dir / "eval.parquet").write_bytes(raw[: len(raw) // 2])
    _reseal(bp_dir, "eval")
    with pytest.raises(BlueprintError, match=r"eval\.parquet.*decode"):
        load_split(params, "eval", bp_dir)


@pytest.mark.parametrize("change", ["dtype", "missing", "extra"])
def test_schema_other_than_the_writers_is_caught(params, bp_dir, change):
    path = bp_dir / "eval.parquet"
    t = pq.read_table(path)
    if change == "dtype":  # int index stored as float: int() would have hidden it
        i = t.column_names.index("index")
        t = t.set_column(i, "index", t.column("index").cast(pa.float64()))
        want = "index.*int64"
    elif change == "missing":  # `stage` has a default: from_record would have filled it in
        t = t.drop_columns(["stage"])
        want = "stage"
    else:
        t = t.append_column("note", pa.array(["x"] * t.num_rows))
        want = "note"
    pq.write_table(t, path, compression="zstd", write_statistics=False)
    _reseal(bp_dir, "eval")
    with pytest.raises(BlueprintError, match=rf"eval\.parquet.*{want}"):
        load_split(params, "eval", bp_dir)


# ---------------------------------------------------------------------- field checks
def _tamper(params, d, fn):
    """Rewrite eval.parquet through the real writer with fn applied, manifest resealed."""
    bps = _good(params, d)
    k = next(i for i, bp in enumerate(bps) if bp.collision_course)
    bps[k] = fn(bps[k])
    write_parquet(bps, d / "eval.parquet")
    _reseal(d, "eval")
    return bps[k].blueprint_id


def _unchecked(bp, **changes):
    """A copy with fields set past __post_init__ (as a buggy or hostile writer could)."""
    out = bp.replace()
    for k, v in changes.items():
        object.__setattr__(out, k, v)
    return out


@pytest.mark.parametrize("tca", [np.nan, -5.0, 40 * 10.0 + 1.0])
def test_bad_threat_tca_is_caught(params, bp_dir, tca):
    bid = _tamper(params, bp_dir, lambda bp: _unchecked(bp, threat_tca_s=np.array([tca])))
    with pytest.raises(BlueprintError, match=rf"{bid}.*threat_tca_s"):
        load_split(params, "eval", bp_dir)


def test_changed_debris_radius_is_caught(params, bp_dir):
    bid = _tamper(params, bp_dir, lambda bp: bp.replace(debris_radius_m=5.0))
    with pytest.raises(BlueprintError, match=rf"{bid}.*debris_radius_m.*5\.0.*50\.0"):
        load_split(params, "eval", bp_dir)


@pytest.mark.parametrize("field", ["sat_radius_m", "margin_m", "agent_mass_kg", "agent_fuel_kg"])
def test_other_params_carried_by_the_blueprint_are_checked(params, bp_dir, field):
    bid = _tamper(params, bp_dir, lambda bp: bp.replace(**{field: getattr(bp, field) * 0.5}))
    with pytest.raises(BlueprintError, match=rf"{bid}.*{field}"):
        load_split(params, "eval", bp_dir)


def test_nan_debris_state_through_the_writer_is_caught(params, bp_dir):
    def nan_debris(bp):
        r = bp.debris_r_m.copy()
        r[0, 1] = np.nan
        return _unchecked(bp, debris_r_m=r)

    bid = _tamper(params, bp_dir, nan_debris)
    with pytest.raises(BlueprintError, match=rf"{bid}.*debris_r_m"):
        load_split(params, "eval", bp_dir)


@pytest.fixture(scope="module")
def one(params):
    return next(bp for bp in ScenarioGenerator(params).build_split("eval") if bp.collision_course)


def _bad_cases(bp):
    r_hat = bp.agent_r_m / np.linalg.norm(bp.agent_r_m)
    v_hat = bp.agent_v_mps / np.linalg.norm(bp.agent_v_mps)
    far = bp.debris_r_m.copy()
    far[0] = r_hat * 2e9
    n = bp.n_debris
    return {
        "agent_r_m": dict(agent_r_m=r_hat * 0.5 * C.R_EARTH_M),
        "agent_v_mps": dict(agent_v_mps=v_hat * 25_000.0),
        "debris_r_m": dict(debris_r_m=far),
        "debris_v_mps": dict(debris_v_mps=np.full((n, 3), np.inf)),
        "agent_fuel_kg": dict(agent_fuel_kg=bp.agent_mass_kg),
        "agent_mass_kg": dict(agent_mass_kg=np.nan),
        "debris_radius_m": dict(debris_radius_m=0.0),
        "sat_radius_m": dict(sat_radius_m=-1.0),
        "margin_m": dict(margin_m=np.nan),
        "threat_index": dict(threat_index=np.array([n])),
        "threat_rel_speed_mps": dict(threat_rel_speed_mps=np.array([np.nan])),
        "threat_miss_m": dict(threat_miss_m=np.full((1, 3), np.nan)),
        "epoch_utc": dict(epoch_utc="2024-13-45T99:00:00"),
        "slot_longitude_deg": dict(slot_longitude_deg=np.inf),
        "index": dict(index=-1),
    }


BAD_FIELDS = ["agent_r_m", "agent_v_mps", "debris_r_m", "debris_v_mps", "agent_fuel_kg",
              "agent_mass_kg", "debris_radius_m", "sat_radius_m", "margin_m", "threat_index",
              "threat_rel_speed_mps", "threat_miss_m", "epoch_utc", "slot_longitude_deg", "index"]


@pytest.mark.parametrize("field", BAD_FIELDS)
def test_validate_names_the_blueprint_and_field(one, field):
    changes = _bad_cases(one)[field]
    with pytest.raises(BlueprintError, match=rf"blueprint [a-z]+-.*{field}"):
        one.replace(**changes)


def test_validate_checks_the_tca_against_the_episode(one):
    tca = float(one.threat_tca_s[0])
    one.validate(horizon_s=tca)
    with pytest.raises(BlueprintError, match=rf"{one.blueprint_id}.*threat_tca_s.*episode"):
        one.validate(horizon_s=tca * 0.99)
