"""The operational profile's learned controllers (satavoid.operational.decision, .train):
the decision head against the rule's own solver, its targets met, the action decoding,
params validation, deterministic training, the model spec, and the saved model flown by
plain SB3 reproducing the evaluated burns."""

from __future__ import annotations

import numpy as np
import pytest

from satavoid.config import ConfigError, parse_params
from satavoid.controllers.model_spec import ModelSpecError
from satavoid.operational import decision as OD
from satavoid.operational import env as OE
from satavoid.operational import train as OT
from satavoid.operational.controllers import CdmSeries, cutoff_index, rule_based

N = 40


def _params(**op):
    small = {"learned": {"ppo": {"total_timesteps": 1344, "n_envs": 4, "rollout_episodes": 2,
                                 "batch_size": 84, "n_epochs": 2},
                         "dqn": {"total_timesteps": 1200, "n_envs": 4, "learning_starts": 200,
                                 "buffer_size": 2000, "select_every_steps": 400},
                         "validation_events": N}}
    return parse_params({"operational": {"chunk_events": N, **small, **op}})

P = _params()
P3 = _params(n_threats=[2, 3])


def _core(params, n=N):
    src = OE.EventSource(params.operational, params.operational.seed)
    core = OE.OperationalCore(params, n)
    pairs = src.get(np.arange(n))
    core.load(np.arange(n), pairs)
    return core, pairs[0][0]


def _fly_rule_through_head(params):
    """The rule expressed as decisions: fire at the cut-off CDM when its combined Pc is
    above the threshold, with target pc_target * plan_margin."""
    cfg = params.operational
    core, ev = _core(params)
    kc = cutoff_index(core.tl.t_cdm_s, core.tl.t_tca_s, cfg.rule_cutoff_h)
    lt = np.full(core.n, np.log10(cfg.pc_target * cfg.plan_margin))
    for k in range(core.K):
        fire = (core.pc_now() > cfg.pc_threshold) & (k == kc)
        core.step_burn(OD.least_burn_rtn(core, fire, lt))
    return core.burns, rule_based(CdmSeries.from_events(ev, cfg.hbr_m), cfg)


@pytest.mark.parametrize("params", [P, P3], ids=["one-threat", "2-3-threats"])
def test_head_reproduces_the_rule_with_the_rules_decisions(params):
    ours, rule = _fly_rule_through_head(params)
    fired = np.linalg.norm(rule, axis=-1) > 0
    assert fired.sum() >= 1  # the fixture has events the rule manoeuvres on
    np.testing.assert_array_equal(np.linalg.norm(ours, axis=-1) > 0, fired)
    np.testing.assert_allclose(ours, rule, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("params", [P, P3], ids=["one-threat", "2-3-threats"])
def test_fired_burn_meets_its_target_and_no_more(params):
    core, _ = _core(params)
    rng = np.random.default_rng(3)
    for _ in range(10):  # to the 10th CDM, random decisions and targets
        pc0 = core.pc_now()
        fire = rng.random(core.n) < 0.5
        lt = rng.uniform(-7, -5, core.n)
        dv = OD.least_burn_rtn(core, fire, lt)
        need = fire & (pc0 > 10.0 ** lt)
        assert (np.linalg.norm(dv, axis=1) > 0).tolist() == need.tolist()
        before_n = core.n_man.copy()
        core.step_burn(dv)
        core.k -= 1  # Pc of the same CDM after the burn
        pc1 = core.pc_now()
        core.k += 1
        assert (pc1[need] <= 10.0 ** lt[need] * (1 + 1e-9)).all()
        # the least burn lands on the target, not far below it (the set is left once)
        assert (pc1[need] >= 0.3 * 10.0 ** lt[need]).all()
        np.testing.assert_array_equal(core.n_man - before_n, need.astype(int))


def test_decode_box_and_discrete():
    lr = P.operational.learned
    fire, lt = OD.decode([[0.5, -1.0], [-0.1, 1.0], [1e-9, 0.0], [3.0, 5.0]], "box", lr)
    assert fire.tolist() == [True, False, True, True]
    lo, hi = lr.target_log10
    np.testing.assert_allclose(lt, [lo, hi, 0.5 * (lo + hi), hi])  # clipped to [-1, 1]
    fire, lt = OD.decode([0, 1, 2, 3], "discrete", lr)
    assert fire.tolist() == [False, True, True, True]
    np.testing.assert_allclose(lt[1:], lr.targets_log10)
    with pytest.raises(ValueError, match=r"\[0, 3\]"):
        OD.decode([4], "discrete", lr)
    with pytest.raises(ValueError, match="kind"):
        OD.decode([0], "multi", lr)
    assert OD.action_space("discrete", lr).n == 4


@pytest.mark.parametrize("over,key", [
    ({"target_log10": [-5.0, -7.0]}, "operational.learned.target_log10"),
    ({"targets_log10": []}, "operational.learned.targets_log10"),
    ({"targets_log10": [-5.0, 0.5]}, "operational.learned.targets_log10"),
    ({"controllers": ["sac"]}, "operational.learned.controllers"),
    ({"dqn": {"learning_starts": 10, "total_timesteps": 5}},
     "operational.learned.dqn.learning_starts"),
    ({"ppo": {"n_envs": 0}}, "operational.learned.ppo.n_envs"),
    ({"ppo": {"select_every_steps": 0}}, "operational.learned.ppo.select_every_steps"),
    ({"validation_seed": 4004}, "operational.learned.validation_seed"),
    ({"validation_seed": 4005}, "operational.learned.validation_seed"),
    ({"validation_events": 0}, "operational.learned.validation_events"),
    ({"dqn": {"last_chance_log10": 0.5}}, "operational.learned.dqn.last_chance_log10"),
    ({"dqn": {"last_chance_log10": -13.0}}, "operational.learned.dqn.last_chance_log10"),
    # a last-chance target at or above pc_threshold (1e-4) would not clear it
    ({"ppo": {"last_chance_log10": -4.0}}, "operational.learned.ppo.last_chance_log10"),
    ({"dqn": {"last_chance_log10": -3.0}}, "operational.learned.dqn.last_chance_log10"),
])
def test_params_errors_name_the_key(over, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_params({"operational": {"learned": over}})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("op-train")
    out = {}
    for algo in OT.ALGOS:
        a = OT.train(P, algo, root / f"{algo}-a", log_mlflow=False, progress=False)
        b = OT.train(P, algo, root / f"{algo}-b", log_mlflow=False, progress=False)
        out[algo] = (root / f"{algo}-a", root / f"{algo}-b", a, b)
    return out


@pytest.mark.parametrize("algo", OT.ALGOS)
def test_training_is_bit_reproducible(trained, algo):
    a, b, ia, ib = trained[algo]
    assert ia["timesteps"] >= getattr(P.operational.learned, algo).total_timesteps
    files = ("progress.csv", "train.json") + (("validation.csv",) if algo == "dqn" else ())
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    # the zip's members (SB3 stamps the entries and data's start_time with the wall clock)
    import json
    import zipfile

    with zipfile.ZipFile(a / "model.zip") as za, zipfile.ZipFile(b / "model.zip") as zb:
        assert za.namelist() == zb.namelist()
        for name in za.namelist():
            x, y = za.read(name), zb.read(name)
            if name == "data":
                x, y = (json.loads(v) for v in (x, y))
                assert x.pop("start_time") != 0 and y.pop("start_time") != 0
            assert x == y, name
    assert not list(a.parent.glob(".*.tmp"))  # the temporary folder was swapped in


@pytest.mark.parametrize("algo", OT.ALGOS)
def test_spec_mismatch_names_the_key(trained, algo):
    path = trained[algo][0] / "model.zip"
    OT.check_spec(path, P, algo)
    other = _params(learned={"targets_log10": [-4.0, -5.0, -6.0]})
    with pytest.raises(ModelSpecError, match=r"operational\.learned\.targets_log10"):
        OT.load_policy(path, other, algo)
    with pytest.raises(ModelSpecError, match="operational_"):
        OT.check_spec(path, P, "dqn" if algo == "ppo" else "ppo")


@pytest.mark.parametrize("algo", OT.ALGOS)
def test_plain_sb3_load_flies_the_evaluated_burns(trained, algo):
    """The saved model is the controller: plain SB3 load + the decision VecEnv reproduce
    policy_burns (what the evaluation flies) exactly."""
    from stable_baselines3 import DQN, PPO

    path = trained[algo][0] / "model.zip"
    _, ev = _core(P)
    ours = OT.policy_burns(OT.load_policy(path, P, algo), algo, P, ev)
    model = {"ppo": PPO, "dqn": DQN}[algo].load(str(path), device="cpu")
    _assert_env_flies(model, P, algo, ours)


def _assert_env_flies(model, params, algo, ours):
    """`model` flown through the decision VecEnv built from `params` gives the burns `ours`."""
    venv = OD.DecisionVecEnv(params, N, OT.kind(params, algo), seed=params.operational.seed,
                             algo=algo)
    obs = venv.reset()
    for _ in range(venv.core.K):
        a, _ = model.predict(obs, deterministic=True)
        before = venv.core.burns.copy()
        obs, _, done, infos = venv.step(a)
    # after the final decision the env reloads the next round: the burns of the first K - 1
    # decisions are compared exactly, the last one through the episode's total delta-v
    np.testing.assert_array_equal(before[:, :-1], ours[:, :-1])
    total = np.array([i["dv_total_mps"] for i in infos])
    np.testing.assert_allclose(total, np.linalg.norm(ours, axis=-1).sum(axis=1), rtol=1e-12,
                               atol=1e-18)
    assert done.all()


def test_training_events_use_their_own_miss_spread_only():
    t = OT.training_params(P)
    want = P.operational.learned.train_nominal_miss_sigma_max
    assert t.operational.nominal_miss_sigma_max == want
    assert P.operational.nominal_miss_sigma_max == 5.5  # the evaluation's is untouched
    none = _params(learned={"train_nominal_miss_sigma_max": None})
    assert OT.training_params(none) is none
    # the same events with their first-CDM miss scaled by 4 / 5.5 (the same draws): every
    # first-CDM Pc is at least as high, and more events need a manoeuvre at the end
    from satavoid.operational import scenario as S

    idx = np.arange(300)
    hi = S.generate(P.operational.model_copy(update={"chunk_events": 300}), idx).pc
    lo = S.generate(t.operational.model_copy(update={"chunk_events": 300}), idx).pc
    assert (lo[:, 0] >= hi[:, 0] * (1 - 1e-9)).all() and (lo[:, 0] > hi[:, 0]).mean() > 0.9
    assert (lo[:, -1] > 1e-4).sum() > (hi[:, -1] > 1e-4).sum()


def _with_last_chance(params, algo, x):
    lr = params.operational.learned
    lr = lr.model_copy(update={algo: getattr(lr, algo).model_copy(
        update={"last_chance_log10": x})})
    return params.model_copy(update={"operational": params.operational.model_copy(
        update={"learned": lr})})


class _Wait:
    """A policy that never fires (SB3's predict signature)."""

    def predict(self, obs, deterministic=True):
        return np.zeros(len(obs), dtype=np.int64), None


@pytest.mark.parametrize("params", [P, P3], ids=["one-threat", "2-3-threats"])
def test_last_chance_fires_only_at_the_final_cdm_above_the_threshold(params):
    """A policy that always waits, flown with and without the last chance: without it,
    some final CDMs stay above pc_threshold (the fixture's missed events); with it,
    exactly those get a burn, at the final CDM only, bringing that Pc to the last chance's
    target (or as far as dv_max allows), and every other burn is unchanged (none)."""
    thr = params.operational.pc_threshold
    on = _with_last_chance(params, "dqn", -4.3)
    _, ev = _core(params)
    off_b = OT.policy_burns(_Wait(), "dqn", params, ev)
    on_b = OT.policy_burns(_Wait(), "dqn", on, ev)
    assert not off_b.any()
    core, _ = _core(params)
    for _ in range(core.K - 1):
        core.step_burn(np.zeros((core.n, 3)))
    high = core.pc_now() > thr
    assert 1 <= high.sum() < core.n  # the fixture has missed events and others
    fired = np.linalg.norm(on_b, axis=-1) > 0
    assert not fired[:, :-1].any()
    np.testing.assert_array_equal(fired[:, -1], high)
    # the forced burn is the head's own least burn to 10^-4.3
    lt = np.full(core.n, -4.3)
    want = OD.least_burn_rtn(core, high, lt)
    core.step_burn(want)
    np.testing.assert_allclose(core.burns[:, -1], on_b[:, -1], rtol=1e-12, atol=1e-18)
    pcf = core.pc_final_linear()
    capped = np.linalg.norm(want, axis=1) >= params.operational.env.dv_max_mps * (1 - 1e-9)
    assert (pcf[high & ~capped] <= 10.0 ** -4.3 * (1 + 1e-9)).all()


def test_last_chance_leaves_decisions_alone_elsewhere():
    core, _ = _core(P)
    rng = np.random.default_rng(5)
    fire, lt = rng.random(core.n) < 0.3, rng.uniform(-6, -4.3, core.n)
    for k in range(core.K):
        f2, l2 = OD.last_chance(core, fire, lt, None, 1e-4)
        np.testing.assert_array_equal(f2, fire)
        np.testing.assert_array_equal(l2, lt)
        f3, l3 = OD.last_chance(core, fire, lt, -5.0, 1e-4)
        forced = f3 & ~fire
        if k < core.K - 1:
            assert not forced.any()
        else:
            np.testing.assert_array_equal(forced, ~fire & (core.pc_now() > 1e-4))
        np.testing.assert_array_equal(l3[fire], lt[fire])  # a firing decision is its own
        np.testing.assert_array_equal(l3[forced], -5.0)
        core.step_burn(np.zeros((core.n, 3)))


def test_last_chance_in_the_training_env_removes_the_missed_penalty():
    """The decision env with the last chance: a waiting policy's episodes never pay
    w_missed unless the forced burn is capped by dv_max; without it, some do."""
    paid = {}
    for lc in (None, -4.3):
        venv = OD.DecisionVecEnv(_with_last_chance(P, "dqn", lc), N, "discrete",
                                 seed=P.operational.seed, algo="dqn")
        venv.reset()
        n_missed = 0
        for _ in range(venv.core.K - 1):
            venv.step(np.zeros(N, dtype=np.int64))
        pcf_before = venv.core.pc_now()
        _, rew, done, infos = venv.step(np.zeros(N, dtype=np.int64))
        assert done.all()
        n_missed = sum(i["pc_final_linear"] > P.operational.pc_threshold for i in infos)
        paid[lc] = (n_missed, int((pcf_before > P.operational.pc_threshold).sum()))
    assert paid[None][0] == paid[None][1] >= 1
    assert paid[-4.3][0] == 0 and paid[-4.3][1] == paid[None][1]


@pytest.mark.parametrize("algo", OT.ALGOS)
def test_last_chance_is_part_of_the_model_spec(trained, algo):
    path = trained[algo][0] / "model.zip"
    assert OT.spec_keys(algo)[-1] == f"operational.learned.{algo}.last_chance_log10"
    other = _params(learned={algo: {"last_chance_log10": -4.3}})
    with pytest.raises(ModelSpecError,
                       match=rf"operational\.learned\.{algo}\.last_chance_log10"):
        OT.load_policy(path, other, algo)
    # the other algorithm's last chance is not this model's business
    OT.check_spec(path, _params(learned={("dqn" if algo == "ppo" else "ppo"):
                                         {"last_chance_log10": -4.3}}), algo)


@pytest.mark.parametrize("params", [P, P3], ids=["one-threat", "2-3-threats"])
def test_the_rule_at_the_final_cdm_is_a_waiting_policy_with_the_last_chance(params):
    """Two code paths, one decision: `rule_final_cdm` (CDM series, the rule's solver) and a
    policy that always waits flown through the decision head with the last chance at the
    rule's target (the core's linear model): the same burns, to 1e-9."""
    from satavoid.operational.controllers import rule_final_cdm

    cfg = params.operational
    _, ev = _core(params)
    rule = rule_final_cdm(CdmSeries.from_events(ev, cfg.hbr_m), cfg)
    lc = _with_last_chance(params, "dqn", float(np.log10(cfg.pc_target * cfg.plan_margin)))
    ours = OT.policy_burns(_Wait(), "dqn", lc, ev)
    fired = np.linalg.norm(rule, axis=-1) > 0
    assert fired[:, -1].sum() >= 1 and not fired[:, :-1].any()
    np.testing.assert_array_equal(np.linalg.norm(ours, axis=-1) > 0, fired)
    np.testing.assert_allclose(ours, rule, rtol=1e-9, atol=1e-15)


def test_plain_sb3_load_of_a_last_chance_model_flies_its_burns(tmp_path):
    """A DQN trained with the last chance, loaded by plain SB3 and flown through the
    decision VecEnv built from its params, reproduces what the evaluation flies, forced
    final-CDM burns included; the same network flown without the last chance differs."""
    from stable_baselines3 import DQN

    lc = _with_last_chance(P, "dqn", -4.3)
    OT.train(lc, "dqn", tmp_path / "dqn", log_mlflow=False, progress=False)
    path = tmp_path / "dqn" / "model.zip"
    _, ev = _core(P)
    ours = OT.policy_burns(OT.load_policy(path, lc, "dqn"), "dqn", lc, ev)
    model = DQN.load(str(path), device="cpu")
    _assert_env_flies(model, lc, "dqn", ours)
    bare = OT.policy_burns(model, "dqn", P, ev)
    np.testing.assert_array_equal(bare[:, :-1], ours[:, :-1])
    fired = np.linalg.norm(ours[:, -1], axis=-1) > 0
    forced = fired & (np.linalg.norm(bare[:, -1], axis=-1) == 0)
    assert forced.any()  # the last chance fired where the network waited


def test_the_env_does_not_fly_a_last_chance_policy_without_it():
    """Params with a last chance for DQN: an env built without saying whose policy it flies
    is an error (it would fly that policy without its last chance); PPO's own env, with its
    discrete head and no last chance, is fine; a head that is not the algorithm's is an
    error."""
    lc = _with_last_chance(P, "dqn", -4.3)
    with pytest.raises(ValueError, match="dqn a last chance.*algo="):
        OD.DecisionVecEnv(lc, 2, "discrete")
    assert OD.DecisionVecEnv(lc, 2, "discrete", algo="dqn").last_chance_log10 == -4.3
    assert OD.DecisionVecEnv(lc, 2, "discrete", algo="ppo").last_chance_log10 is None
    assert OD.DecisionVecEnv(P, 2, "discrete").last_chance_log10 is None
    with pytest.raises(ValueError, match="decision head"):
        OD.DecisionVecEnv(P, 2, "box", algo="dqn")
