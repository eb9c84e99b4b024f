"""The `relative` observation: frame invariance, threat ordering, exact feature values."""

import math

import numpy as np
import pytest

from satavoid.env.core import BatchedCore
from satavoid.env.observation import (
    CLIP,
    GLOBAL_FEATURES,
    SLOT_FEATURES,
    obs_dim,
    observe,
    observe_f64,
)
from satavoid.scenario.generator import ScenarioGenerator
from tests.conftest import make_params
from tests.test_env import _blueprint, _geo_state

# slot layout: rr(3) rv(3) unit v(3) unit miss(3) log speed, log miss, tca, mask
RR, RV, UV, UM, LSPEED, LMISS, TCA, MASK = (slice(0, 3), slice(3, 6), slice(6, 9),
                                            slice(9, 12), 12, 13, 14, 15)


@pytest.fixture(scope="module")
def params():
    return make_params({"env": {"max_steps": 60, "obs_debris": 6, "relative_slots": None},
                        "scenario": {"n_debris": [3, 6], "max_debris": 6}})


def _slots(params, obs):
    n = params.env.obs_debris
    return obs[:, GLOBAL_FEATURES:].reshape(len(obs), n, SLOT_FEATURES)


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_observation_is_invariant_under_a_rotation_of_the_scene(params):
    """Everything in `relative` is agent-centred RTN: rotating the whole inertial scene
    (agent, nominal, debris) about any axis leaves the observation unchanged. An ECI
    component leaking into it would make this fail."""
    gen = ScenarioGenerator(params)
    bps = gen.build_split("validation", 4)
    core = BatchedCore(params, 4, "eval")
    core.load(np.arange(4), bps)
    rng = np.random.default_rng(3)
    for _ in range(3):  # a few steps of random thrust, so agent and nominal differ
        core.step(rng.uniform(-1, 1, (4, 3)))
    ref = observe(core)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + math.sin(1.1) * k + (1 - math.cos(1.1)) * k @ k  # Rodrigues
    core.r[:] = core.r @ rot.T
    core.v[:] = core.v @ rot.T
    core._geom = None
    out = observe(core)
    assert out.shape == (4, obs_dim(params))
    np.testing.assert_allclose(out, ref, atol=2e-6)
    assert np.abs(ref).max() > 0.1  # not trivially zero


def test_threat_slot_features_are_exact(params):
    """A head-on threat 200 s out, passing 12 m radially outward of the satellite at
    30 m/s along-track, plus a receding and a far crossing object: the threat takes slot 0
    with the unit vectors, speed, miss and time to closest approach it was built with."""
    r, v = _geo_state()  # at (R, 0, 0) moving +y: R = +x, T = +y, N = +z
    speed = 30.0
    miss = np.array([12.0, 0.0, 0.0])
    rel_v = np.array([0.0, -speed, 0.0])
    rel_r = miss - rel_v * 200.0
    receding = (np.array([0.0, -3000.0, 0.0]), np.array([0.0, -5.0, 0.0]))
    crossing = (np.array([0.0, 0.0, 90_000.0]), np.array([0.0, 0.0, -10.0]))
    deb_r = np.array([r + receding[0], r + rel_r, r + crossing[0]])
    deb_v = np.array([v + receding[1], v + rel_v, v + crossing[1]])
    core = BatchedCore(params, 1, "eval", capacity=3)
    core.load([0], [_blueprint(deb_r, deb_v, threats=[1])])
    slots = _slots(params, observe(core))[0]
    t = slots[0]
    r_eff = 60.0
    np.testing.assert_allclose(t[RR], rel_r / params.env.position_scale_m, atol=1e-6)
    np.testing.assert_allclose(t[RV], rel_v / params.env.velocity_scale_mps, atol=1e-6)
    np.testing.assert_allclose(t[UV], [0.0, -1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(t[UM], [1.0, 0.0, 0.0], atol=1e-5)
    assert t[LSPEED] == pytest.approx(math.log10(1 + speed) / 3, rel=1e-5)
    assert t[LMISS] == pytest.approx(math.log10(1 + 12.0 / r_eff) / 3, rel=1e-4)
    assert t[TCA] == pytest.approx(0.2, rel=1e-5)
    assert t[MASK] == 1.0
    # the other two are not threats within the horizon, so they follow by distance: the
    # receding one (3 km; no closest approach ahead) then the crossing one (90 km; closest
    # approach in 9000 s, beyond the 3600 s horizon, at which its time is capped)
    np.testing.assert_allclose(slots[1][RR], receding[0] / params.env.position_scale_m,
                               atol=1e-6)
    assert slots[1][TCA] == 0.0
    np.testing.assert_allclose(slots[2][UV], [0, 0, -1], atol=1e-6)
    assert slots[2][TCA] == pytest.approx(params.env.threat_horizon_s / 1000.0, rel=1e-5)
    # padding slots are all zero
    assert not slots[3:].any()
    # moving the satellite 30 m radially inward turns the miss to 42 m on the same side
    core.r[0, 0] -= np.array([30.0, 0, 0])
    core._geom = None
    t2 = _slots(params, observe(core))[0][0]
    np.testing.assert_allclose(t2[UM], [1.0, 0.0, 0.0], atol=1e-5)
    assert t2[LMISS] == pytest.approx(math.log10(1 + 42.0 / r_eff) / 3, rel=1e-3)


def test_relative_slots_keep_the_most_threatening_slots(params):
    from satavoid.config import ConfigError

    few = make_params({"env": {"max_steps": 60, "obs_debris": 6, "relative_slots": 2},
                       "scenario": {"n_debris": [3, 6], "max_debris": 6}})
    bps = ScenarioGenerator(params).build_split("validation", 3)
    full, cut = (BatchedCore(p, 3, "eval") for p in (params, few))
    for core in (full, cut):
        core.load(np.arange(3), bps)
    a, b = observe(full), observe(cut)
    assert b.shape == (3, obs_dim(few)) == (3, GLOBAL_FEATURES + 2 * SLOT_FEATURES)
    np.testing.assert_array_equal(b, a[:, :GLOBAL_FEATURES + 2 * SLOT_FEATURES])
    assert a[:, GLOBAL_FEATURES + 2 * SLOT_FEATURES:].any()  # the cut slots were not empty
    with pytest.raises(ConfigError, match="relative_slots"):
        make_params({"env": {"obs_debris": 6, "relative_slots": 7},
                     "scenario": {"max_debris": 6, "n_debris": [3, 6]}})


def _reference_observe(core):
    """The `relative` observation in plain numpy (einsum, linalg.norm, where): the
    expressions the env's kernels replaced, kept as the reference they must equal bit for
    bit (trained weights depend on the observation's bits)."""
    from satavoid.env.observation import (
        OFFSET_SCALE_M,
        OFFSET_V_SCALE_MPS,
        SPEED_REF_MPS,
        TCA_SCALE_S,
        relative_slots,
        threat_order,
    )

    p = core.params
    rel_r, rel_v = core.relative()
    d = np.linalg.norm(rel_r, axis=-1)
    vv = np.einsum("bni,bni->bn", rel_v, rel_v)
    rv_dot = np.einsum("bni,bni->bn", rel_r, rel_v)
    t_star = np.maximum(-rv_dot / np.maximum(vv, 1e-300), 0.0)
    miss = np.linalg.norm(rel_r + rel_v * t_star[..., None], axis=-1)
    d = np.where(core.mask, d, np.inf)
    miss = np.where(core.mask, miss, np.inf)
    horizon = p.env.threat_horizon_s
    k = min(relative_slots(p), core.N)
    order = threat_order(d, t_star, miss, horizon)[:, :k]
    geometry = (d, t_star, miss)

    def pick(x):
        return np.take_along_axis(x, order if x.ndim == 2 else order[..., None], axis=1)

    rel_r, rel_v, t_star, miss, mask = map(pick, (rel_r, rel_v, t_star, miss, core.mask))
    r, v = core.agent_r, core.agent_v
    rh = r / np.linalg.norm(r, axis=-1, keepdims=True)
    h = np.cross(r, v)
    nh = h / np.linalg.norm(h, axis=-1, keepdims=True)
    basis = np.stack([rh, np.cross(nh, rh), nh], axis=-2)
    rr = np.einsum("bij,bnj->bni", basis, rel_r) / p.env.position_scale_m
    rv = np.einsum("bij,bnj->bni", basis, rel_v) / p.env.velocity_scale_mps
    lmiss = np.log10(1.0 + np.where(np.isfinite(miss), miss, 1e12) / core.r_eff[:, None]) / 3.0
    tca = np.minimum(t_star, horizon) / TCA_SCALE_S
    speed = np.linalg.norm(rv, axis=-1) * p.env.velocity_scale_mps
    lspeed = np.log10(1.0 + speed / SPEED_REF_MPS) / 3.0
    uv = rv / np.maximum(np.linalg.norm(rv, axis=-1, keepdims=True), 1e-300)
    mv = np.einsum("bij,bnj->bni", basis, rel_r + rel_v * t_star[..., None])
    um = mv / np.maximum(np.linalg.norm(mv, axis=-1, keepdims=True), 1e-300)
    slots = np.concatenate([rr, rv, uv, um, lspeed[..., None], lmiss[..., None],
                            tca[..., None], mask[..., None].astype(float)], axis=-1)
    slots = np.where(mask[..., None], slots, 0.0)
    from satavoid.astro.dynamics import rtn_basis

    out = np.zeros((core.B, obs_dim(p)))
    out[:, 0] = core.fuel / np.maximum(core.fuel0, 1e-12)
    nb = rtn_basis(core.nominal_r, core.nominal_v)
    out[:, 1:4] = np.einsum("bij,bj->bi", nb, core.agent_r - core.nominal_r) / OFFSET_SCALE_M
    out[:, 4:7] = np.einsum("bij,bj->bi", nb, core.agent_v - core.nominal_v) / OFFSET_V_SCALE_MPS
    out[:, GLOBAL_FEATURES:GLOBAL_FEATURES + SLOT_FEATURES * k] = slots.reshape(core.B, -1)
    return out, geometry


def assert_bits_equal(a, b, what=""):
    """Equal bytes (so -0.0 != +0.0 and NaN payloads count), with numpy's report if not."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    if a.tobytes() != b.tobytes():
        np.testing.assert_array_equal(a, b, err_msg=what)
        u = f"u{a.itemsize}"
        bad = np.flatnonzero(a.reshape(-1).view(u) != b.reshape(-1).view(u))
        raise AssertionError(f"{what}: equal values, different bits (signed zeros?) {bad[:5]}")


@pytest.mark.parametrize("slots", [None, 3])
def test_observation_kernels_equal_the_numpy_reference_bit_for_bit(slots):
    """observe() (numba slot kernel, fused threat geometry) against the plain numpy
    expressions, over drawn scenarios with random thrust, through the encounters: equal
    bytes, not just close."""
    from satavoid.env.core import threat_geometry

    p = make_params({"env": {"max_steps": 40, "obs_debris": 12, "relative_slots": slots},
                     "scenario": {"n_debris": [2, 12], "max_debris": 12}})
    bps = ScenarioGenerator(p).build_split("validation", 6)
    core = BatchedCore(p, 6, "train")
    core.load(np.arange(6), bps)
    rng = np.random.default_rng(11)
    seen_masked = False
    for step in range(30):
        ref, (d, t_star, miss) = _reference_observe(core)
        assert_bits_equal(observe_f64(core), ref, f"observation, step {step}")
        assert_bits_equal(observe(core), np.clip(ref, -CLIP, CLIP).astype(np.float32))
        rel_r, rel_v = core.relative()
        d2, t_star2, miss2, _ = threat_geometry(rel_r, rel_v, core.mask)
        assert_bits_equal(d2, d, "distance")
        assert_bits_equal(t_star2, t_star, "t*")
        assert_bits_equal(miss2, miss, "projected miss")
        seen_masked |= bool((~core.mask).any())
        core.step(rng.uniform(-1, 1, (6, 3)) * (step % 3 != 0))
    assert seen_masked  # padded slots were part of the comparison
