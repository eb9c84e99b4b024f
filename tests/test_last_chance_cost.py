"""`operational.learned.<algo>.last_chance_cost` (decision.DecisionVecEnv): the training-only
cost of the burn the last chance forces. Checked against the probe it replaces
(docs/probes/dqn_late_burn_cost.py, the reports/operational-seeds-dqn-late-cost* studies'
recipe): the same rewards and episode returns bit for bit, and a DQN trained with the knob
has the probe-trained one's weights; off, nothing changes (nor the params hash)."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

import satavoid.operational.decision as OD
from satavoid.config import ConfigError, parse_params
from satavoid.operational import train as OT
from tests.test_probe_late_burn_cost import _probe

N = 48
SMALL = {"total_timesteps": 1200, "n_envs": 4, "learning_starts": 200, "buffer_size": 2000,
         "select_every_steps": 400}


def _params(**dqn):
    return parse_params({"operational": {"chunk_events": N, "learned": {
        "validation_events": 40, "dqn": {"last_chance_log10": -4.3, **dqn}}}})


def _fly(params, fire_at):
    """(rewards (K, N), the final step's infos) of one round of N events, every row firing
    with the cheapest target at CDM `fire_at` (None: always waiting)."""
    venv = OD.DecisionVecEnv(params, N, "discrete", seed=params.operational.seed, algo="dqn")
    venv.reset()
    rewards = []
    for k in range(venv.core.K):
        _, r, done, infos = venv.step(np.full(N, 1 if k == fire_at else 0, dtype=np.int64))
        rewards.append(r)
    assert done.all()
    return np.array(rewards), infos


@pytest.mark.parametrize("fire_at", [None, 18, 20])
def test_the_knob_charges_what_the_probe_charged_bit_for_bit(monkeypatch, fire_at):
    base, base_inf = _fly(_params(), fire_at)
    knob, knob_inf = _fly(_params(last_chance_cost=2.5), fire_at)
    _probe().patch(2.5, setattr=monkeypatch.setattr)
    probe, probe_inf = _fly(_params(), fire_at)
    monkeypatch.undo()
    assert knob.dtype == probe.dtype == np.float32
    np.testing.assert_array_equal(knob, probe)
    assert [i["last_chance_cost"] for i in knob_inf] == [i["last_chance_cost"]
                                                         for i in probe_inf]
    assert [i["episode"]["r"] for i in knob_inf] == [i["episode"]["r"] for i in probe_inf]
    forced = np.array([i["last_chance_cost"] for i in knob_inf]) < 0
    if fire_at == 20:  # the final CDM: a policy that fires there itself is never charged
        assert not forced.any()
        np.testing.assert_array_equal(knob, base)
    else:
        assert forced.any()
        np.testing.assert_array_equal(knob[:-1], base[:-1])


def test_off_changes_nothing_and_keeps_the_hash():
    base, inf = _fly(_params(), None)
    assert all("last_chance_cost" not in i for i in inf)
    assert _params().hash() == _params(last_chance_cost=None).hash()
    assert _params().hash() != _params(last_chance_cost=1.0).hash()
    assert _params(last_chance_cost=1.0).hash() != _params(last_chance_cost=2.0).hash()


@pytest.mark.parametrize("over, key", [
    ({"dqn": {"last_chance_cost": 1.0}}, "operational.learned.dqn.last_chance_cost"),
    ({"ppo": {"last_chance_cost": 1.0}}, "operational.learned.ppo.last_chance_cost"),
    ({"dqn": {"last_chance_log10": -4.3, "last_chance_cost": -1.0}},
     "operational.learned.dqn.last_chance_cost"),
])
def test_params_errors_name_the_key(over, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        parse_params({"operational": {"learned": over}})


def _weights(path: Path) -> bytes:
    with zipfile.ZipFile(path) as z:
        return z.read("policy.pth")


def test_a_knob_trained_dqn_is_the_probe_trained_one(tmp_path, monkeypatch):
    """The same steps, the same seed: the knob's training and the probe's (its patch on the
    knob-less params) give the same weights and validation rows, and they differ from a
    training without the cost."""
    knob = _params(last_chance_cost=1.0, **SMALL)
    bare = _params(**SMALL)
    OT.train(knob, "dqn", tmp_path / "knob", log_mlflow=False, progress=False)
    OT.train(bare, "dqn", tmp_path / "bare", log_mlflow=False, progress=False)
    _probe().patch(1.0, setattr=monkeypatch.setattr)
    OT.train(bare, "dqn", tmp_path / "probe", log_mlflow=False, progress=False)
    monkeypatch.undo()
    k, p, b = (tmp_path / d for d in ("knob", "probe", "bare"))
    assert _weights(k / "model.zip") == _weights(p / "model.zip")
    assert _weights(k / "final.zip") == _weights(p / "final.zip")
    assert (k / "validation.csv").read_bytes() == (p / "validation.csv").read_bytes()
    assert _weights(k / "final.zip") != _weights(b / "final.zip")
