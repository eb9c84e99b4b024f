"""docs/probes/dqn_late_burn_cost.py: the cost it adds to the training env is exactly `cost`
per burn the last chance forced (the final step of the events that waited above the
threshold), nothing elsewhere; and its evaluation refuses seed folders it did not train."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import satavoid.operational.decision as OD
from satavoid.config import parse_params

ROOT = Path(__file__).resolve().parents[1]
N = 48


def _probe():
    spec = importlib.util.spec_from_file_location(
        "dqn_late_burn_cost", ROOT / "docs" / "probes" / "dqn_late_burn_cost.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


P = parse_params({"operational": {"chunk_events": N,
                                  "learned": {"dqn": {"last_chance_log10": -4.3}}}})


def _fly(actions_of_step):
    """Rewards (K, N), the final step's infos, and the rows above the threshold at the final
    CDM, of one round of N events flown with `actions_of_step(k)`."""
    venv = OD.DecisionVecEnv(P, N, "discrete", seed=P.operational.seed, algo="dqn")
    venv.reset()
    rewards, hot = [], None
    for k in range(venv.core.K):
        if k == venv.core.K - 1:
            hot = venv.core.pc_now() > P.operational.pc_threshold
        _, r, done, infos = venv.step(actions_of_step(k))
        rewards.append(r)
    assert done.all()
    return np.array(rewards), infos, hot


@pytest.mark.parametrize("fire_at", [None, 18])
def test_the_cost_is_charged_once_per_forced_burn(monkeypatch, fire_at):
    """Always waiting: every event above the threshold at the final CDM pays `cost` once,
    there, in its reward and its episode return. Firing at CDM 18 first: only the events
    still above it at the final CDM pay."""
    def act(k):
        return np.full(N, 1 if k == fire_at else 0, dtype=np.int64)

    base, base_inf, hot = _fly(act)
    _probe().patch(2.5, setattr=monkeypatch.setattr)
    got, inf, hot2 = _fly(act)
    assert (hot == hot2).all() and hot.sum() >= 1
    np.testing.assert_array_equal(got[:-1], base[:-1])
    np.testing.assert_allclose(got[-1] - base[-1], -2.5 * hot, atol=1e-5)
    assert [i["last_chance_cost"] for i in inf] == list(-2.5 * hot)
    np.testing.assert_allclose([i["episode"]["r"] - b["episode"]["r"]
                                for i, b in zip(inf, base_inf)], -2.5 * hot, atol=1e-9)
    monkeypatch.undo()  # the env is the pipeline's again
    again, _, _ = _fly(act)
    np.testing.assert_array_equal(again, base)


def test_firing_at_the_final_cdm_is_not_charged(monkeypatch):
    """A policy that fires itself at the final CDM is not forced: no cost."""
    base, _, hot = _fly(lambda k: np.full(N, 1 if k == 20 else 0, dtype=np.int64))
    _probe().patch(2.5, setattr=monkeypatch.setattr)
    got, inf, _ = _fly(lambda k: np.full(N, 1 if k == 20 else 0, dtype=np.int64))
    assert len(base) == 21 and hot.sum() >= 1  # CDM 20 is the final one
    np.testing.assert_array_equal(got, base)
    assert all(i["last_chance_cost"] == 0 for i in inf)


def test_evaluate_refuses_folders_this_probe_did_not_train(tmp_path):
    probe = _probe()
    params = tmp_path / "params.yaml"
    import yaml

    params.write_text(yaml.safe_dump(P.model_dump(mode="json"), sort_keys=False))
    d = tmp_path / "work" / "models" / "dqn-seed1"
    d.mkdir(parents=True)
    with pytest.raises(SystemExit, match="not a finished `train` of this probe"):
        probe._evaluate(str(params), 1.0, [1], str(tmp_path / "work"), str(tmp_path / "out"))
    # trained by the pipeline (no cost recorded), or with another cost: refused too
    for rec in ({"params_hash": P.hash(), "seed": 1},
                {"params_hash": P.hash(), "seed": 1, "last_chance_cost": 2.0}):
        (d / "train.json").write_text(json.dumps(rec))
        with pytest.raises(SystemExit, match="not a finished `train` of this probe"):
            probe._evaluate(str(params), 1.0, [1], str(tmp_path / "work"),
                            str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()
