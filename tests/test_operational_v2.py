"""The operational env's v2 training recipe (params.yaml's default; params-operational-v1.yaml
turns it off): the fused-history features, the unnecessary-manoeuvre reward and the
late-start replay rounds (satavoid.operational.env). The tests start from the v1 switches
and turn each on, so "off" is checked to be the v1 env exactly."""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.config import ConfigError, OperationalEnvConfig, parse_params
from satavoid.operational import env as OE
from satavoid.operational.decision import DecisionVecEnv
from satavoid.risk.pc import pc_foster

N = 24
V1 = {"history_features": False, "w_unnecessary": 0.0, "late_start_fraction": 0.0}
P = parse_params({"operational": {"chunk_events": N, "env": V1}})
CFG = P.operational
V2 = {"history_features": True, "w_unnecessary": 1.0, "late_start_fraction": 0.5,
      "late_start_cdms": 3}


@pytest.fixture(scope="module")
def pairs():
    return OE.EventSource(CFG, CFG.seed).get(np.arange(N))


def _core(pairs, k0=0, **over):
    core = OE.OperationalCore(P, len(pairs), OE.env_params(P, **over))
    core.load(np.arange(len(pairs)), pairs, k0)
    return core


def _gls(pairs, k):
    """Fused miss by whitened least squares over CDMs 0..k (independent of the core's
    information sums): minimise sum_j |L_j^-1 (r_j - x)|^2, C_j = L_j L_j^T."""
    out = []
    for ev, c in pairs:
        a, b = [], []
        for j in range(k + 1):
            li = np.linalg.inv(np.linalg.cholesky(ev.cov[c, 0, j]))
            a.append(li)
            b.append(li @ ev.r_rel[c, 0, j])
        out.append(np.linalg.lstsq(np.vstack(a), np.concatenate(b), rcond=None)[0])
    return np.array(out)


def test_features_off_in_v1_and_appended_when_on(pairs):
    base, v2 = _core(pairs), _core(pairs, history_features=True)
    assert OE.features(base.ep) == OE.FEATURES and base.observe().shape == (N, OE.OBS_DIM)
    names = [f[0] for f in OE.features(v2.ep)]
    assert names[:OE.OBS_DIM] == [f[0] for f in OE.FEATURES] and len(names) == OE.OBS_DIM + 3
    for _k in range(base.K):
        a, b = base.observe(), v2.observe()
        np.testing.assert_array_equal(b[:, :OE.OBS_DIM], a)  # the 21 are unchanged
        assert b.shape == (N, OE.OBS_DIM + 3) and np.isfinite(b).all()
        dv = np.zeros((N, 3))
        dv[::3] = [1e-4, -2e-4, 5e-5]
        base.step_burn(dv)
        v2.step_burn(dv)


@pytest.mark.parametrize("k", [0, 1, 6, 20])
def test_fused_miss_is_the_weighted_least_squares_estimate(pairs, k):
    core = _core(pairs, history_features=True)
    for _ in range(k):
        core.step_burn(np.zeros((N, 3)))
    np.testing.assert_allclose(core.fused_r_rel()[:, 0], _gls(pairs, k), rtol=1e-9, atol=1e-6)
    late = _core(pairs, k0=k, history_features=True)  # a late start received CDMs 0..k0
    np.testing.assert_allclose(late.fused_r_rel(), core.fused_r_rel(), rtol=1e-12, atol=1e-9)
    if k == 0:  # one CDM: the fused miss is that CDM's, and so is its Pc feature
        np.testing.assert_allclose(core.fused_r_rel(), core.r_rel[:, :, 0], atol=1e-9)
        o = core.observe()
        np.testing.assert_allclose(o[:, -1], o[:, 5], atol=1e-6)


def test_fused_features_follow_the_burns(pairs):
    core = _core(pairs, history_features=True)
    for _ in range(4):
        core.step_burn(np.zeros((N, 3)))
    core.step_burn(np.tile([0.0, 1e-3, 0.0], (N, 1)))
    rf = core.fused_r_rel()[:, 0] - core.shift  # burns move the fused miss by the same shift
    pc = pc_foster(rf, core.v_rel[:, 0], core.cov[:, 0, core.k[0]], CFG.hbr_m)
    want = (np.clip(np.log10(np.maximum(pc, 1e-300)), -12, 0) + 6) / 6
    np.testing.assert_allclose(core.observe()[:, -1], want, atol=1e-6)


def test_unnecessary_manoeuvre_cost(pairs):
    core = _core(pairs, w_unnecessary=2.5)
    dv = np.zeros((N, 3))
    dv[: N // 2] = [0.0, 1e-4, 0.0]  # half the events burn once
    for k in range(core.K):
        res = core.step_burn(dv if k == 3 else np.zeros((N, 3)))
    pc0 = np.array([ev.pc[c, -1] for ev, c in pairs])  # final CDM, no burn
    want = -2.5 * ((np.arange(N) < N // 2) & (pc0 < CFG.pc_threshold))
    np.testing.assert_array_equal(res.components["unnecessary_cost"], want)
    assert want.any() and (want == 0).any()
    off = _core(pairs)
    for _k in range(off.K):
        res = off.step_burn(np.zeros((N, 3)))
    assert "unnecessary_cost" not in res.components  # off: the v1 reward, no new term


# training-like events: more of them above the threshold late (as training_params does)
PT = parse_params({"operational": {"chunk_events": N, "nominal_miss_sigma_max": 2.0,
                                   "env": V1}})


def _rounds(ep_over, n_rounds=12, seed=4005):
    env = DecisionVecEnv(PT, 8, "discrete", ep=OE.env_params(PT, **ep_over))
    env.seed(seed)
    env.reset()
    out = []
    for _ in range(n_rounds):
        k0 = env._k0
        ev = [env.core.src[i] for i in range(env.num_envs)]
        idx = [int(e.index[c]) for e, c in ev]
        pc0 = [float(e.pc[c, k0]) for e, c in ev]
        steps = 0
        while True:
            _, _, done, infos = env.step(np.zeros(env.num_envs, np.int64))
            steps += 1
            if done.all():
                break
        out.append((k0, idx, pc0, steps, infos[0]["episode"]["l"]))
    return out


def test_late_start_rounds_replay_hot_states_deterministically():
    a, b = _rounds(V2), _rounds(V2)
    assert a == b  # the same stream and seed: the same rounds
    K = OE.OperationalCore(P, 1).K
    late = [r for r in a if r[0] > 0]
    fresh = [r for r in a if r[0] == 0]
    assert late and fresh
    seen = {i for r in fresh for i in r[1]}
    for k0, idx, pc0, steps, ln in late:
        assert K - 3 <= k0 <= K - 1 and steps == ln == K - k0
        assert min(pc0) > CFG.pc_threshold  # hot at k0, no burn
        assert set(idx) <= seen  # replays of events already played
    for _k0, _idx, _pc0, steps, ln in fresh:
        assert steps == ln == K
    # fresh rounds keep their stream positions: the same as without late starts
    plain = [r[1] for r in _rounds({}, n_rounds=len(fresh))]
    assert [r[1] for r in fresh] == plain


def test_v2_params_validated_with_the_key_named():
    for key, bad in (("late_start_fraction", 1.0), ("late_start_cdms", 0),
                     ("w_unnecessary", -1.0), ("history_features", "yes")):
        with pytest.raises(ConfigError, match=key):
            parse_params({"operational": {"env": {key: bad}}})
    with pytest.raises(ValueError, match="late_start_cdms"):
        DecisionVecEnv(P, 2, "discrete", ep=OE.env_params(P, late_start_cdms=99))
    with pytest.raises(ValueError, match="late_start_fraction"):
        OE.env_params(P, late_start_fraction=-0.1)


def test_params_default_to_v2_and_the_v1_ablation_file_turns_it_off():
    from pathlib import Path

    from satavoid.cli import merge
    from satavoid.config import read_yaml

    root = Path(__file__).resolve().parents[1]
    e = parse_params(read_yaml(root / "params.yaml")).operational.env
    assert e.history_features and e.w_unnecessary > 0 and e.late_start_fraction > 0
    merged = merge(read_yaml(root / "params.yaml"), read_yaml(root / "params-operational-v1.yaml"))
    e1 = parse_params(merged).operational.env
    assert not e1.history_features and e1.w_unnecessary == 0 and e1.late_start_fraction == 0
    # v1 differs from params.yaml in the three v2 switches only
    v1, v2 = e1.model_dump(), e.model_dump()
    assert {k for k in v2 if v1[k] != v2[k]} == {"history_features", "w_unnecessary",
                                                 "late_start_fraction"}


def test_env_params_have_one_definition_the_config_model():
    # the core takes the params' own section: no second set of defaults to drift
    assert OE.OperationalEnvParams is OperationalEnvConfig
    assert OE.env_params(P) is P.operational.env
    ep = OE.env_params(parse_params({}))
    assert ep == OperationalEnvConfig() and ep.history_features and ep.w_unnecessary == 1.0
    over = OE.env_params(P, pool_events=8)
    assert over.pool_events == 8 and over.model_dump() == {**P.operational.env.model_dump(),
                                                           "pool_events": 8}
    with pytest.raises(ConfigError, match=r"operational\.env\.no_such_key: unknown key"):
        OE.env_params(P, no_such_key=1)
