"""Probe (docs/operational.md "The last chance"): DQN with the last chance, and a
training-only cost on the burn the last chance forces, so that waiting for it is not free.

With the last chance (params-operational-dqn-last-chance.yaml) DQN learns to wait: a wait at
the final CDM above pc_threshold becomes a burn to 10^last_chance_log10, the missed penalty
is never charged, and the small delta-v saving of an earlier burn is not learned (1.24x the
rule's delta-v). Here every burn the last chance forces costs COST reward units more in the
training env (`DecisionVecEnv`) only: flight (`train.policy_burns`), validation and the
evaluation are unchanged, so the selected checkpoint is judged on the real metrics. COST 1
is `operational.env.w_unnecessary`'s weight: a burn forced 8 h before TCA counted like a
manoeuvre that was not needed (an operator's emergency manoeuvre). A probe, not a pipeline
option: it patches the training env for its own process.

    satavoid apply-profile params-operational-dqn-last-chance.yaml --params tmp/lcc/params.yaml
    NUMBA_NUM_THREADS=1 .venv/bin/python docs/probes/dqn_late_burn_cost.py train \\
        tmp/lcc/params.yaml 1.0 SEED tmp/lcc/work/models/dqn-seedSEED   # one per seed
    .venv/bin/python docs/probes/dqn_late_burn_cost.py evaluate tmp/lcc/params.yaml 1.0 \\
        1,2 tmp/lcc/work reports/operational-seeds-dqn-late-cost

At 1.2M steps (`--set operational.learned.dqn.total_timesteps=1200000 --set
operational.learned.dqn.exploration_fraction=0.05` on apply-profile) five seeds passed issue
18's check with numpy unpinned (reports/operational-seeds-dqn-late-cost-1.2M); pinned, seed 5
fails by delta-v (reports/operational-seeds-dqn-late-cost-1.2M-pinned; docs/operational.md).
At 1.6M steps (`total_timesteps=1600000`, `exploration_fraction=0.0375`: the same 60k-step
epsilon decay), pinned, all five seeds pass (reports/operational-seeds-dqn-late-cost-1.6M).

`train` writes the run's folder as `operational.train.train` does, its train.json with
"last_chance_cost": COST added; `evaluate` checks every seed's folder was trained so (a
missing or other folder is an error: the seed study would silently train it without the
cost), then flies them with the rule, no-action and the oracle on the evaluation events
(`operational.seeds.run`, which keeps a finished folder of the same params hash) and records
the cost and this probe in the study's info.
"""

from __future__ import annotations

# isort: off
import satavoid  # noqa: F401  first: satavoid.simd's pins before numpy and torch load
# isort: on
import json
import sys
from pathlib import Path

import numpy as np

import satavoid.operational.decision as OD
from satavoid.config import resolve_params
from satavoid.fileio import atomic_write_json

PROBE = "docs/probes/dqn_late_burn_cost.py"


def patch(cost: float, setattr=setattr) -> None:
    """In this process, every training-env step charges `cost` per burn the last chance
    forced (decision.last_chance's rows that waited and were made to fire). `setattr`: a
    test's undoable one (pytest's monkeypatch.setattr)."""
    last_chance, step_wait = OD.last_chance, OD.DecisionVecEnv.step_wait

    def recorded(core, fire, log10_target, *args):
        out = last_chance(core, fire, log10_target, *args)
        core.forced_by_last_chance = out[0] & ~np.asarray(fire, bool).reshape(core.n)
        return out

    def charged(self):
        self.core.forced_by_last_chance = np.zeros(self.core.n, bool)
        obs, rew, done, infos = step_wait(self)
        extra = -cost * self.core.forced_by_last_chance
        for i, info in enumerate(infos):
            info["last_chance_cost"] = float(extra[i])
            if "episode" in info:  # the forced burn is the episode's last step
                info["episode"]["r"] += float(extra[i])
        return obs, (rew + extra).astype(np.float32), done, infos

    setattr(OD, "last_chance", recorded)
    setattr(OD.DecisionVecEnv, "step_wait", charged)


def _train(params_path: str, cost: float, seed: int, out: str) -> None:
    from satavoid.operational.train import train

    params = resolve_params(params_path)
    if params.operational.learned.dqn.last_chance_log10 is None:
        raise SystemExit(f"{params_path}: operational.learned.dqn.last_chance_log10 is off; "
                         "apply params-operational-dqn-last-chance.yaml first")
    patch(cost)
    info = train(params, "dqn", out, seed=seed, log_mlflow=False, progress=False)
    f = Path(out) / "train.json"
    rec = json.loads(f.read_text())
    atomic_write_json(f, {**rec, "last_chance_cost": cost, "probe": PROBE})
    print({**info, "last_chance_cost": cost}, flush=True)


def _evaluate(params_path: str, cost: float, seeds: list[int], work: str, out: str) -> None:
    from satavoid.operational import seeds as S

    params = resolve_params(params_path)
    for s in seeds:
        f = Path(work) / "models" / f"dqn-seed{s}" / "train.json"
        rec = json.loads(f.read_text()) if f.is_file() else {}
        if rec.get("last_chance_cost") != cost or rec.get("params_hash") != params.hash():
            raise SystemExit(f"{f}: not a finished `train` of this probe with cost {cost} on "
                             f"{params_path} (found {rec or 'nothing'})")
    S.run(params, params_path, seeds, ["dqn"], work=work, out=out,
          info_extra={"probe": PROBE, "last_chance_cost": {"dqn": cost}})


def main() -> None:
    cmd, params_path, cost = sys.argv[1], sys.argv[2], float(sys.argv[3])
    if cmd == "train":
        _train(params_path, cost, int(sys.argv[4]), sys.argv[5])
    elif cmd == "evaluate":
        _evaluate(params_path, cost, [int(x) for x in sys.argv[4].split(",")], sys.argv[5],
                  sys.argv[6])
    else:
        raise SystemExit(f"usage: {PROBE} train|evaluate ... (see its docstring)")


if __name__ == "__main__":
    main()
