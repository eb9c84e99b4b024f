"""Probe (docs/operational.md "DQN's value of waiting"): params' operational DQN trained
with the squared TD loss instead of SB3's Huber loss (smooth L1, beta 1), everything else
as `satavoid operational-train dqn`. A probe, not a pipeline option: SB3's DQN has the Huber
loss written into its train(); this swaps it for the one process. It prints the validation
rows as the training goes (every operational.learned.dqn.select_every_steps) and writes the
run's folder as train() does.

    NUMBA_NUM_THREADS=1 .venv/bin/python docs/probes/dqn_mse_loss.py SEED [OUT_DIR]
"""

from __future__ import annotations

# isort: off
import satavoid  # noqa: F401  first: satavoid.simd's pins before numpy and torch load
# isort: on
import sys

import stable_baselines3.dqn.dqn as sb3_dqn
import torch.nn.functional as F

from satavoid.config import load_params
from satavoid.operational.train import train


class _SquaredLoss:
    """Stands in for torch.nn.functional inside SB3's dqn module (it uses smooth_l1_loss only)."""

    smooth_l1_loss = staticmethod(F.mse_loss)


def main() -> None:
    seed = int(sys.argv[1])
    out = sys.argv[2] if len(sys.argv) > 2 else f"tmp/probe-mse/dqn-seed{seed}"
    sb3_dqn.F = _SquaredLoss
    info = train(load_params("params.yaml"), "dqn", out, seed=seed, log_mlflow=False,
                 progress=False)
    print(info, flush=True)


if __name__ == "__main__":
    main()
