"""Gymnasium conventions of satavoid/SatAvoid-v0 (issue 15, item 2): the registered time
limit, rgb_array rendering, is_success in the final info, what a seed selects and the id
the reset info reports, the batched gymnasium VectorEnv behind make_vec, the documented
info keys, and both environment checkers."""

from __future__ import annotations

import math
import re
import time
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator
from gymnasium.vector import AutoresetMode, VectorEnv

from satavoid import ENV_ID
from satavoid.astro import constants as C
from satavoid.config import Params
from satavoid.env.core import BatchedCore
from satavoid.env.gym_env import SatAvoidEnv
from satavoid.env.observation import observe
from satavoid.scenario.blueprint import Blueprint
from satavoid.scenario.generator import ScenarioGenerator, Stage
from tests.conftest import make_params

DOCS = Path(__file__).resolve().parents[1] / "docs" / "env.md"
DEFAULT_STEPS = Params().env.max_steps


@pytest.fixture(scope="module")
def params():
    return make_params({"env": {"max_steps": 60}})


def _quiet_blueprint(n_debris: int = 3, **kw) -> Blueprint:
    """A GEO agent with a few debris 20-60 km away moving with it: nothing ever comes near."""
    r = np.array([C.R_GEO_M, 0.0, 0.0])
    v = np.array([0.0, math.sqrt(C.MU_EARTH_M3PS2 / C.R_GEO_M), 0.0])
    off = np.array([[0.0, 20e3 * (k + 1), 1e3 * k] for k in range(n_debris)]).reshape(-1, 3)
    base = dict(split="test", index=7, seed=0, epoch_utc="2024-12-03T00:00:00", agent_r_m=r,
                agent_v_mps=v, agent_mass_kg=1000.0, agent_fuel_kg=300.0,
                debris_r_m=r + off, debris_v_mps=np.tile(v, (n_debris, 1)), threat_index=[],
                threat_tca_s=[], threat_miss_m=np.zeros((0, 3)), threat_rel_speed_mps=[],
                debris_radius_m=50.0, sat_radius_m=5.0, margin_m=5.0)
    base.update(kw)
    return Blueprint(**base)


def _run(env, action=None, limit=5000):
    """Step until the episode ends: (steps, terminated, truncated, infos of every step)."""
    action = np.zeros(3) if action is None else action
    infos = []
    for n in range(1, limit + 1):
        _, _, te, tr, info = env.step(action)
        infos.append(info)
        if te or tr:
            return n, te, tr, infos
    raise AssertionError(f"episode did not end in {limit} steps")


# --------------------------------------------------------------------------- 1: time limit
def test_spec_carries_the_default_episode_length():
    spec = gymnasium.spec(ENV_ID)
    assert spec.max_episode_steps == DEFAULT_STEPS
    assert spec.vector_entry_point is not None


def test_time_limit_and_the_env_truncate_on_the_same_step(params):
    env = gymnasium.make(ENV_ID, params=Params())
    assert env.spec.max_episode_steps == DEFAULT_STEPS
    env.reset(options={"blueprint": _quiet_blueprint()})
    n, te, tr, infos = _run(env)
    # the env ended the episode itself (an outcome, not "running"), on the TimeLimit's step
    assert (n, te, tr) == (DEFAULT_STEPS, False, True)
    assert infos[-1]["outcome"] == "success"
    # shorter episodes in the params: the env truncates first, the wrapper never cuts
    env = gymnasium.make(ENV_ID, params=params)
    for _ in range(2):  # and the wrapper's counter restarts with the next episode
        env.reset(options={"blueprint": _quiet_blueprint()})
        n, te, tr, infos = _run(env)
        assert (n, te, tr) == (params.env.max_steps, False, True)
        assert infos[-1]["outcome"] == "success"


def test_longer_episodes_than_registered_are_flagged():
    long = make_params({"env": {"max_steps": DEFAULT_STEPS + 50}})
    with pytest.warns(UserWarning, match=r"max_episode_steps=1050"):
        env = gymnasium.make(ENV_ID, params=long)
    assert env.spec.max_episode_steps == DEFAULT_STEPS  # what the wrapper does, as warned
    with warnings.catch_warnings():  # the entry point cannot see make's max_episode_steps
        warnings.simplefilter("ignore")
        env = gymnasium.make(ENV_ID, params=long, max_episode_steps=long.env.max_steps)
    assert env.spec.max_episode_steps == long.env.max_steps
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gymnasium.make(ENV_ID, params=make_params({"env": {"max_steps": DEFAULT_STEPS}}))


# --------------------------------------------------------------------------- 2: rendering
def test_metadata_declares_rgb_array():
    entry = load_env_creator(gymnasium.spec(ENV_ID).entry_point)
    for meta in (SatAvoidEnv.metadata, entry.metadata):
        assert meta["render_modes"] == ["rgb_array"]
        assert meta["render_fps"] > 0
    with pytest.raises(ValueError, match="render_mode 'human'.*rgb_array"):
        SatAvoidEnv(make_params(), render_mode="human")


def test_rgb_array_frames_have_a_fixed_size_and_follow_the_encounter(params):
    env = gymnasium.make(ENV_ID, params=params, render_mode="rgb_array")
    env.reset(seed=3)
    frames = [env.render()]
    times = []
    for k in range(8):
        env.step(np.array([0.0, 1.0, 0.0]) if k < 4 else np.zeros(3))
        t0 = time.perf_counter()
        frames.append(env.render())
        times.append(time.perf_counter() - t0)
    h, w = frames[0].shape[:2]
    for f in frames:
        assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.shape == (h, w, 3)
        assert f.std() > 10  # a picture, not a blank canvas
    assert h >= 300 and w >= 600
    assert not np.array_equal(frames[0], frames[1])  # the scene and the text line move
    assert not np.array_equal(frames[4], frames[5])
    # reuses one figure: fast enough to record every step (the brief asks < ~50 ms; the
    # bound here leaves room for a loaded test machine)
    assert float(np.median(times)) < 0.15, times
    env.close()


def test_rendering_changes_nothing_and_costs_nothing_when_off(params):
    acts = np.random.default_rng(4).uniform(-1, 1, (25, 3))

    def rollout(mode):
        env = SatAvoidEnv(params, render_mode=mode)
        out = [env.reset(seed=8)[0]]
        for a in acts:
            obs, r, te, tr, info = env.step(a)
            if mode:
                env.render()
            out.append((obs.tobytes(), r, te, tr, info))
            if te or tr:
                break
        return env, out

    plain, a = rollout(None)
    drawn, b = rollout("rgb_array")
    assert np.array_equal(a[0], b[0]) and a[1:] == b[1:]
    assert plain._renderer is None and plain._history is None  # nothing recorded
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None


def test_render_collection(params):
    env = gymnasium.make(ENV_ID, params=params, render_mode="rgb_array_list")
    assert isinstance(env, gymnasium.wrappers.RenderCollection)
    env.reset(seed=1)
    for _ in range(3):
        env.step(np.zeros(3))
    frames = env.render()
    assert len(frames) == 4 and all(f.shape == frames[0].shape for f in frames)
    env.close()


def _moviepy_stub(monkeypatch, clips: list):
    """moviepy as far as RecordVideo uses it: ImageSequenceClip(frames, fps).write_videofile
    (records what it was given; writes a placeholder file)."""
    import sys
    import types

    class ImageSequenceClip:
        def __init__(self, frames, fps):
            self.frames, self.fps = list(frames), fps
            clips.append(self)

        def write_videofile(self, path, logger=None):
            Path(path).write_bytes(b"stub")

    mods = {name: types.ModuleType(name) for name in
            ("moviepy", "moviepy.video", "moviepy.video.io", "moviepy.video.io.ImageSequenceClip")}
    mods["moviepy.video.io.ImageSequenceClip"].ImageSequenceClip = ImageSequenceClip
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)


def test_record_video_records_every_frame(params, tmp_path, monkeypatch):
    """RecordVideo needs moviepy (gymnasium[other]); without it, this runs RecordVideo over
    a stand-in encoder that keeps the frames it is handed."""
    clips: list = []
    try:
        import moviepy  # noqa: F401
    except ImportError:
        _moviepy_stub(monkeypatch, clips)
    env = gymnasium.make(ENV_ID, params=params, render_mode="rgb_array")
    env = gymnasium.wrappers.RecordVideo(env, str(tmp_path / "videos"),
                                         episode_trigger=lambda e: True,
                                         name_prefix="encounter")
    env.reset(seed=1)
    for _ in range(3):
        env.step(np.zeros(3))
    env.close()
    assert [p.name for p in (tmp_path / "videos").glob("*.mp4")] == ["encounter-episode-0.mp4"]
    if clips:  # the stand-in: the reset's frame and one per step, at the env's render_fps
        (clip,) = clips
        assert len(clip.frames) == 4 and clip.fps == SatAvoidEnv.metadata["render_fps"]
        assert all(f.dtype == np.uint8 and f.shape == clip.frames[0].shape
                   for f in clip.frames)


# --------------------------------------------------------------------------- 3: is_success
def test_final_info_carries_outcome_and_is_success(params_factory):
    p = params_factory({"env": {"max_steps": 60}})
    env = SatAvoidEnv(p)
    env.reset(seed=0)  # collision course, coasting: a collision
    n, te, tr, infos = _run(env)
    assert te and infos[-1]["outcome"] == "collision" and infos[-1]["is_success"] is False
    assert all("is_success" not in i for i in infos[:-1])
    env.reset(options={"blueprint": _quiet_blueprint()})
    *_, infos = _run(env)
    assert infos[-1]["outcome"] == "success" and infos[-1]["is_success"] is True
    env.reset(options={"blueprint": _quiet_blueprint(agent_fuel_kg=0.5)})
    *_, infos = _run(env, np.ones(3))
    assert infos[-1]["outcome"] == "fuel_depleted" and infos[-1]["is_success"] is False
    tight = SatAvoidEnv(params_factory({"env": {"max_steps": 30,
                                                "station_keeping_tolerance_m": 100.0}}))
    tight.reset(options={"blueprint": _quiet_blueprint()})
    *_, infos = _run(tight, np.array([0.0, 1.0, 0.0]))
    assert infos[-1]["outcome"] == "timeout" and infos[-1]["is_success"] is False


def test_sb3_eval_callback_sees_a_success_rate(params):
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    class Coast:  # the no-action controller as an SB3 "model"
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 3), np.float32), state

    env = Monitor(SatAvoidEnv(params))
    cb = EvalCallback(env)
    cb._is_success_buffer = []
    evaluate_policy(Coast(), env, n_eval_episodes=2, callback=cb._log_success_callback)
    assert cb._is_success_buffer == [False, False]  # the coasting agent collides


# --------------------------------------------------------------------------- 4: seeds, ids
def test_unseeded_resets_play_the_split_in_order_under_its_own_ids(params):
    gen = ScenarioGenerator(params)
    stored = gen.build_split("eval", 2)
    env = SatAvoidEnv(params, split="eval")
    for bp in stored:
        _, info = env.reset()
        assert info["blueprint_id"] == bp.blueprint_id and env.blueprint.equals(bp)
    # the split's own seed is the split's stream: eval-00000 again
    _, info = env.reset(seed=params.scenario.eval.seed)
    assert info["blueprint_id"] == "eval-00000" and env.blueprint.equals(stored[0])
    _, info = env.reset(options={"index": 0})  # a position in the current stream: replay
    assert info["blueprint_id"] == "eval-00000" and env.blueprint.equals(stored[0])
    _, info = env.reset()  # and on from there
    assert info["blueprint_id"] == "eval-00001" and env.blueprint.equals(stored[1])


def test_a_seed_selects_a_stream_and_the_id_says_which(params):
    gen = ScenarioGenerator(params)
    env = SatAvoidEnv(params, split="eval")
    obs0, info0 = env.reset(seed=0)
    played = env.blueprint
    assert info0["blueprint_id"] == "eval-00000/seed=0"  # not the stored eval-00000
    assert played.equals(gen.draw(0, 0, split="eval"))
    assert not played.equals(gen.draw(params.scenario.eval.seed, 0, split="eval"))
    _, info1 = env.reset()
    assert info1["blueprint_id"] == "eval-00001/seed=0"
    assert env.blueprint.equals(gen.draw(0, 1, split="eval"))
    obs0b, info0b = env.reset(seed=0)  # the same seed: the same scenario and id
    assert info0b == info0 and env.blueprint.equals(played) and np.array_equal(obs0, obs0b)
    _, info = env.reset(seed=0, options={"index": 5})
    assert info["blueprint_id"] == "eval-00005/seed=0"
    assert env.blueprint.equals(gen.draw(0, 5, split="eval"))


def test_stage_overrides_are_part_of_the_id(params):
    env = SatAvoidEnv(params, split="train")
    env.set_stage(debris_radius_m=25.0, collision_probability=0.5)
    _, info = env.reset()
    assert info["blueprint_id"] == "train-00000/collision_probability=0.5/debris_radius_m=25"
    stage = Stage(name="train", collision_probability=0.5, debris_radius_m=25.0)
    assert env.blueprint.equals(ScenarioGenerator(params).draw(
        params.scenario.train.seed, 0, stage=stage, split="train"))
    env.set_stage(debris_radius_m=params.scenario.debris_radius_m, collision_probability=None)
    _, info = env.reset()  # an override equal to the scenario's value changes nothing
    assert info["blueprint_id"] == "train-00001"


def test_options_blueprint_plays_exactly_that_blueprint(params):
    bp = ScenarioGenerator(params).draw(params.scenario.eval.seed, 4, split="eval")
    env = SatAvoidEnv(params, reward_set="eval", split="train")
    obs, info = env.reset(seed=9, options={"blueprint": bp.to_record()})
    assert info["blueprint_id"] == "eval-00004" and env.blueprint.equals(bp)
    core = BatchedCore(params, 1, "eval", capacity=params.scenario.max_debris)
    core.load([0], [bp])
    assert np.array_equal(obs, observe(core)[0])
    # a blueprint drawn from another stream than its split's says so
    other = ScenarioGenerator(params).draw(0, 4, split="eval")
    _, info = env.reset(options={"blueprint": other})
    assert info["blueprint_id"] == "eval-00004/seed=0"
    with pytest.raises(ValueError, match="'episode'.*blueprint, index"):
        env.reset(options={"episode": 3})
    with pytest.raises(ValueError, match="index"):
        env.reset(options={"index": -1})


# --------------------------------------------------------------------------- 5: vector env
def _vec_pair(params, n, **kw):
    fast = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                              params=params, **kw)
    mode = kw.pop("autoreset_mode", AutoresetMode.NEXT_STEP)
    sync = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", params=params,
                              vector_kwargs={"autoreset_mode": mode}, **kw)
    return fast, sync


def _assert_infos_equal(a: dict, b: dict, where: str):
    assert set(a) == set(b), (where, set(a) ^ set(b))
    for k in a:
        if isinstance(a[k], dict):
            _assert_infos_equal(a[k], b[k], f"{where}/{k}")
        elif k == "final_obs":
            assert all((x is None and y is None) or np.array_equal(x, y)
                       for x, y in zip(a[k], b[k])), (where, k)
        else:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, (where, k)
            assert np.array_equal(a[k], b[k]), (where, k, a[k], b[k])


@pytest.mark.parametrize("kw", [{}, {"autoreset_mode": AutoresetMode.SAME_STEP},
                                {"autoreset_mode": AutoresetMode.DISABLED},
                                {"max_episode_steps": 7}])
def test_vector_entry_point_equals_n_single_envs(params, kw):
    n = 3
    fast, sync = _vec_pair(params, n, **dict(kw))
    assert isinstance(fast.unwrapped, VectorEnv) and fast.unwrapped.core.B == n
    assert fast.single_observation_space == sync.single_observation_space
    assert fast.single_action_space == sync.single_action_space
    assert fast.observation_space == sync.observation_space
    assert fast.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"]
    oa, ia = fast.reset(seed=21)
    ob, ib = sync.reset(seed=21)
    assert np.array_equal(oa, ob) and oa.dtype == ob.dtype
    _assert_infos_equal(ia, ib, "reset")
    # small throttles: the threats still hit, so episodes end and sub-envs autoreset
    acts = np.random.default_rng(5).uniform(-0.005, 0.005, (45, n, 3)).astype(np.float32)
    ended = 0
    for k, a in enumerate(acts):
        ra, rb = fast.step(a), sync.step(a)
        for x, y, name in zip(ra[:4], rb[:4], ("obs", "reward", "terminated", "truncated")):
            assert x.dtype == y.dtype and np.array_equal(x, y), (k, name)
        _assert_infos_equal(ra[4], rb[4], f"step {k}")
        done = ra[2] | ra[3]
        ended += int(np.sum(done))
        if fast.metadata["autoreset_mode"] == AutoresetMode.DISABLED and done.any():
            if not done.all():
                with pytest.raises(RuntimeError, match=r"sub-envs \[.*\] ended"):
                    fast.step(a)
            oa, ia = fast.reset(options={"reset_mask": done})
            ob, ib = sync.reset(options={"reset_mask": done})
            assert np.array_equal(oa, ob)
            _assert_infos_equal(ia, ib, f"reset after step {k}")
    assert ended >= n  # the comparison crossed episode ends and autoresets
    fast.close()
    sync.close()


def test_unseeded_vector_env_deals_the_split_out(params):
    vec = gymnasium.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                             params=params, split="eval")
    _, info = vec.reset()
    assert list(info["blueprint_id"]) == ["eval-00000", "eval-00001"]
    stored = ScenarioGenerator(params).build_split("eval", 2)
    for i in range(2):
        assert vec.unwrapped.core.blueprints[i].equals(stored[i])
    seen = {0: [], 1: []}
    for _ in range(45):
        *_, info = vec.step(np.zeros((2, 3), np.float32))
        for i in np.nonzero(info.get("_blueprint_id", np.zeros(2, bool)))[0]:
            seen[i].append(info["blueprint_id"][i])
    # sub-env i plays the split's episodes i, i + 2, i + 4, ...
    assert seen[0][:1] == ["eval-00002"] and seen[1][:1] == ["eval-00003"], seen


# --------------------------------------------------------------------------- 6: info keys
def _documented(section: str) -> dict[str, str]:
    text = DOCS.read_text()
    m = re.search(rf"^#+ {re.escape(section)}\s*$(.*?)(?=^#)", text, re.M | re.S)
    assert m, f"docs/env.md has no section {section!r}"
    rows = re.findall(r"^\|\s*`([^`]+)`\s*\|\s*([^|]+?)\s*\|", m.group(1), re.M)
    return dict(rows)


TYPES = {"str": str, "float": float, "bool": bool, "int": int}


def test_docs_table_lists_exactly_the_info_keys(params):
    env = SatAvoidEnv(params)
    _, reset_info = env.reset(seed=0)
    *_, infos = _run(env)
    step, final = infos[0], infos[-1]
    doc_reset = _documented("Reset info")
    doc_step = _documented("Step info")
    doc_final = _documented("Final step info")
    assert set(doc_reset) == set(reset_info)
    assert set(doc_step) == set(step)
    assert set(doc_final) == set(final) - set(step)
    for doc, info in ((doc_reset, reset_info), (doc_step, step), (doc_final, final)):
        for key, typ in doc.items():
            assert type(info[key]) is TYPES[typ], (key, typ, type(info[key]))


# --------------------------------------------------------------------------- 7: checkers
def test_gymnasium_and_sb3_checkers_pass_with_rendering(params):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gymnasium.make(ENV_ID, params=params, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no checker warning either
        check_env(env.unwrapped)
    sb3_check_env(SatAvoidEnv(params, render_mode="rgb_array"), warn=True)
    sb3_check_env(SatAvoidEnv(params), warn=True)
