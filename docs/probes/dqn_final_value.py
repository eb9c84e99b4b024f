"""Probe (docs/operational.md "DQN's value of waiting"): how an operational DQN values
waiting at the final CDM.

The last decision's reward is deterministic given the state (pc_final is the final CDM's Pc
with the burns made, linear model), so the exact value of waiting there is that reward. For
every event of the validation stream (operational.learned.validation_seed) whose Pc with the
policy's burns is still above pc_threshold at the final CDM, this prints the policy's
Q(wait) beside the exact value and how often the policy waits (a missed event).

    .venv/bin/python docs/probes/dqn_final_value.py models/operational/dqn/final.zip \
        [--reward-scale 1.0] [--events 10000]

--reward-scale: the factor the model's training rewards carried (Q is divided by it).
"""

from __future__ import annotations

# isort: off
import satavoid  # noqa: F401  first: satavoid.simd's pins before numpy and torch load
# isort: on
import argparse
import copy

import numpy as np
import torch

from satavoid.config import load_params
from satavoid.operational import evaluate as E
from satavoid.operational.selection import validation_config
from satavoid.operational.train import load_policy, policy_burns


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model")
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--reward-scale", type=float, default=1.0)
    ap.add_argument("--events", type=int, default=None)
    a = ap.parse_args()
    p = load_params(a.params)
    cfg = validation_config(p)
    model = load_policy(a.model, p, "dqn")
    q_wait, exact, q_fire = [], [], []

    def at_final(core) -> None:
        if core.k[0] != core.K - 1:  # every row of a chunk is at the same CDM
            return
        with torch.no_grad():
            q = model.q_net(torch.as_tensor(core.observe())).numpy() / a.reward_scale
        alert = core.pc_now() > p.operational.pc_threshold
        waited = copy.deepcopy(core).step_burn(np.zeros((core.n, 3))).reward
        q_wait.append(q[alert, 0])
        exact.append(waited[alert])
        q_fire.append(q[alert, 1:].max(axis=1))

    for ev in E.chunks(cfg, a.events):
        policy_burns(model, "dqn", p, ev, on_decision=at_final)
    q_wait, exact, q_fire = map(np.concatenate, (q_wait, exact, q_fire))
    n = a.events or cfg.events
    print(f"{a.model}: {len(q_wait)} of {n} validation events reach the final CDM with Pc > "
          f"{p.operational.pc_threshold:g} (with the policy's burns)")
    if len(q_wait):
        print(f"  Q(wait): median {np.median(q_wait):.2f} [{q_wait.min():.2f}, "
              f"{q_wait.max():.2f}]; exact value of waiting: median {np.median(exact):.2f} "
              f"[{exact.min():.2f}, {exact.max():.2f}]; best Q(fire): median "
              f"{np.median(q_fire):.2f}")
        print(f"  the policy waits (missed events) on {int((q_wait > q_fire).sum())}")


if __name__ == "__main__":
    main()
