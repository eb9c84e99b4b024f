"""Probe (docs/operational.md "DQN's value of waiting"): params' operational DQN with a
distributional critic, sb3-contrib's QR-DQN (quantile regression, 200 quantiles), instead of
SB3's DQN; every hyperparameter, the env, the reward and the checkpoint selection as
`satavoid operational-train dqn`. The question: SB3's DQN learns the rare missed-event
penalty towards a median (its Huber loss); QR-DQN learns the return's quantiles and acts on
their mean. A probe, not a pipeline option (sb3-contrib is not a dependency of satavoid):

    pip install --no-deps --target /tmp/sb3c_lib sb3-contrib==2.9.2   # MIT, matches SB3
    PYTHONPATH=/tmp/sb3c_lib NUMBA_NUM_THREADS=1 .venv/bin/python docs/probes/qrdqn.py SEED \
        [OUT_DIR] [--params params.yaml]

It prints the validation rows as the training goes (every
operational.learned.dqn.select_every_steps) and writes the run's folder as train() does.
"""

from __future__ import annotations

# isort: off
import satavoid  # noqa: F401  first: satavoid.simd's pins before numpy and torch load
# isort: on
import argparse

from sb3_contrib import QRDQN

import satavoid.operational.train as OT
from satavoid.config import load_params


def make_qrdqn(params, algo: str, env, seed: int):
    assert algo == "dqn"
    kw = OT.dqn_kwargs(params, seed)
    kw["policy_kwargs"] = {**kw["policy_kwargs"], "n_quantiles": 200}
    return QRDQN("MlpPolicy", env, **kw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seed", type=int)
    ap.add_argument("out", nargs="?")
    ap.add_argument("--params", default="params.yaml")
    a = ap.parse_args()
    OT.make_model = make_qrdqn  # train() builds its model through this name
    info = OT.train(load_params(a.params), "dqn", a.out or f"tmp/probe-qrdqn/seed{a.seed}",
                    seed=a.seed, log_mlflow=False, progress=False)
    print(info, flush=True)


if __name__ == "__main__":
    main()
