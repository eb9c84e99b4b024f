"""Checkpoint selection of the operational learned controllers
(satavoid.operational.selection): it chooses, it does not perturb the training, and its
scores are the evaluation's numbers on a stream of their own."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from satavoid.config import parse_params
from satavoid.operational import evaluate as E
from satavoid.operational import selection as SEL
from satavoid.operational import train as OT
from satavoid.operational.criteria import flat_metrics
from satavoid.sweep.trial import weights_sha256

N = 40
SMALL = {"ppo": {"total_timesteps": 1344, "n_envs": 4, "rollout_episodes": 2, "batch_size": 84,
                 "n_epochs": 2},
         "dqn": {"total_timesteps": 1208, "n_envs": 4, "learning_starts": 200,
                 "buffer_size": 2000}}
# DQN: 1208 = 4 x 302 is reached inside a rollout of 16 steps (the run ends at 1216), the
# case where the last periodic check would have repeated the final model's
EVERY = {"ppo": 504, "dqn": 302}


def _params(algo: str, every):
    other = "dqn" if algo == "ppo" else "ppo"
    learned = {algo: {**SMALL[algo], "select_every_steps": every},
               other: {**SMALL[other], "select_every_steps": None}, "validation_events": N}
    return parse_params({"operational": {"chunk_events": N, "learned": learned}})


@pytest.fixture(scope="module", params=OT.ALGOS)
def runs(request, tmp_path_factory):
    algo = request.param
    root = tmp_path_factory.mktemp(f"sel-{algo}")
    with_sel = _params(algo, EVERY[algo])
    info = OT.train(with_sel, algo, root / "sel", log_mlflow=False, progress=False)
    OT.train(_params(algo, None), algo, root / "plain", log_mlflow=False, progress=False)
    return algo, with_sel, root, info


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_selection_does_not_change_what_is_trained(runs):
    algo, _, root, _ = runs
    final = weights_sha256(root / "sel" / "final.zip")
    assert final == weights_sha256(root / "plain" / "model.zip")
    assert not (root / "plain" / "validation.csv").exists()
    assert not (root / "plain" / "final.zip").exists()


def test_every_checkpoint_is_validated_and_the_best_is_kept(runs):
    algo, params, root, info = runs
    rows = _rows(root / "sel" / "validation.csv")
    steps = [int(r["timesteps"]) for r in rows]
    total = info["timesteps"]
    every, configured = EVERY[algo], SMALL[algo]["total_timesteps"]
    # at the first step past each multiple of every below the configured total, and the
    # final model (once, also when SB3's last rollout ends past that total)
    assert steps[-1] == total >= configured
    assert len(steps) == -(-configured // every)
    assert all(s < configured for s in steps[:-1])
    assert all(b > a for a, b in zip(steps, steps[1:]))
    parsed = [{"timesteps": int(r["timesteps"]), "pass": r["pass"] == "True",
               "pc_final_mean": float(r["pc_final_mean"]),
               "dv_cmps_mean": float(r["dv_cmps_mean"])} for r in rows]
    best = SEL.select(parsed)
    assert [r["selected"] == "True" for r in rows] == [i == best for i in range(len(rows))]
    assert info["selected_timesteps"] == parsed[best]["timesteps"]
    same = weights_sha256(root / "sel" / "model.zip") == weights_sha256(root / "sel" / "final.zip")
    assert same == (parsed[best]["timesteps"] == total)
    OT.load_policy(root / "sel" / "model.zip", params, algo)  # the kept model carries its spec


def test_the_score_is_the_evaluation_on_the_validation_stream(runs):
    """The selected checkpoint's row equals an evaluation by `evaluate` of the kept model on
    the validation stream (events of their own: not the evaluation's)."""
    algo, params, root, _ = runs
    vcfg = SEL.validation_config(params)
    assert vcfg.seed == params.operational.learned.validation_seed != params.operational.seed
    model = OT.load_policy(root / "sel" / "model.zip", params, algo)
    rec = E.evaluate(vcfg, N, ("rule_based", algo),
                     learned={algo: lambda ev: OT.policy_burns(model, algo, params, ev)})
    m = E.metrics(rec, vcfg, vcfg.seed)
    x = flat_metrics(m[algo], m["rule_based"])
    row = next(r for r in _rows(root / "sel" / "validation.csv") if r["selected"] == "True")
    for k in ("pc_final_mean", "missed_rate", "unnecessary_rate", "dv_cmps_mean"):
        assert float(row[k]) == pytest.approx(x[k], rel=1e-12, abs=1e-300), k
    ev_val = E.S.generate(vcfg, np.arange(4))
    ev_eval = E.S.generate(params.operational, np.arange(4))
    assert not np.array_equal(ev_val.pc, ev_eval.pc)


def test_rank_key_order():
    def row(t, ok, pc, dv):
        return {"timesteps": t, "pass": ok, "pc_final_mean": pc, "dv_cmps_mean": dv}

    rows = [row(1, False, 1e-9, 0.1), row(2, True, 1e-5, 0.9), row(3, True, 1e-6, 0.9),
            row(4, True, 1e-6, 0.5), row(5, True, 1e-6, 0.5)]
    assert SEL.select(rows) == 4  # pass, then risk, then delta-v, then the later
    assert SEL.select(rows[:4]) == 3
    assert SEL.select(rows[:3]) == 2
    assert SEL.select(rows[:1]) == 0  # nothing passes: still the best there is
    with pytest.raises(ValueError, match="no validated checkpoint"):
        SEL.select([])


def test_the_validators_cached_no_burn_flights_change_nothing():
    """Flying the no-burn reference once (the validator's `bases`) gives bit-identical
    records to flying it per evaluation."""
    params = _params("dqn", None)
    cfg = params.operational.model_copy(update={"chunk_events": N // 2})
    evs = list(E.chunks(cfg, N))
    assert len(evs) == 2
    names = ("no_action", "rule_based", "optimal")
    a = E.evaluate(cfg, controllers=names, events=evs)
    b = E.evaluate(cfg, controllers=names, events=evs,
                   bases=[E.no_burn_flight(ev, cfg) for ev in evs])
    assert a.keys() == b.keys()
    for c in names:
        assert a[c].keys() == b[c].keys()
        for k in a[c]:
            np.testing.assert_array_equal(a[c][k], b[c][k], err_msg=f"{c}.{k}")
    with pytest.raises(ValueError, match="bases"):
        E.evaluate(cfg, N, names, bases=[None, None])
    with pytest.raises(ValueError, match="bases"):
        E.evaluate(cfg, controllers=names, events=evs, bases=[None])
