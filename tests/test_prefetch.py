"""Background scenario draws (satavoid.env.prefetch): the same episodes, only sooner."""

import time
import warnings

import numpy as np
import pytest

from satavoid.env.vec_env import SatAvoidVecEnv
from satavoid.scenario.generator import Stage
from tests.conftest import make_params


@pytest.fixture(scope="module")
def params():
    # short episodes: many resets, i.e. many draws to prefetch
    return make_params({"env": {"max_steps": 12}})


def _ids(env):
    return [(bp.index, bp.epoch_utc, bp.stage, float(bp.agent_r_m[0])) for bp in
            env.core.blueprints]


def _run(params, prefetch: bool, kill_worker_at: int | None = None):
    """Observations, rewards, dones and blueprint ids of a vec env driven through a stage
    change and a re-seed, waiting for the worker to start so that draws are prefetched."""
    env = SatAvoidVecEnv(params, 3, seed=21, prefetch=prefetch)
    out = [env.reset()]
    ids = _ids(env)
    if prefetch:  # let the spawned worker start (it imports satavoid: ~2 s)
        deadline = time.monotonic() + 60.0
        while env._prefetch._ready == {} and time.monotonic() < deadline:
            env._prefetch._drain()
            time.sleep(0.05)
    rng = np.random.default_rng(4)
    for t in range(150):
        if t == 50:
            env.set_stage(Stage(name="hard", collision_probability=1.0, debris_radius_m=80.0))
        if t == 100:
            env.seed(22)
            out.append(env.reset())
        if kill_worker_at is not None and t == kill_worker_at:
            env._prefetch._proc.kill()
            env._prefetch._proc.join()
        o, r, d, infos = env.step(rng.uniform(-1, 1, (3, 3)))
        out += [o, r.astype(np.float32)[None], d.astype(np.float32)[None]]
        ids += _ids(env)
        time.sleep(0.002)  # a learner's step takes longer than the env's: time to prefetch
    stats = (env._prefetch.hits, env._prefetch.misses) if env._prefetch else (0, 0)
    env.close()
    return out, ids, stats


def test_prefetched_draws_are_the_inline_draws(params):
    ref, ref_ids, _ = _run(params, prefetch=False)
    got, got_ids, (hits, misses) = _run(params, prefetch=True)
    assert hits > 20, (hits, misses)  # the worker really served draws
    assert misses >= 3  # the stage change and the re-seed discarded pending draws
    assert got_ids == ref_ids
    assert len(got) == len(ref)
    for a, b in zip(got, ref):
        assert a.tobytes() == b.tobytes()
    assert len(set(ref_ids)) > 30  # many distinct episodes were compared


def test_a_dead_worker_falls_back_to_inline_draws(params):
    ref, ref_ids, _ = _run(params, prefetch=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got, got_ids, (hits, _) = _run(params, prefetch=True, kill_worker_at=70)
    assert hits > 5
    assert any("prefetch worker failed" in str(w.message) for w in caught)
    assert got_ids == ref_ids
    assert all(a.tobytes() == b.tobytes() for a, b in zip(got, ref))
