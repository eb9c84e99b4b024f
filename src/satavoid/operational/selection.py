"""Checkpoint selection of the operational learned controllers (docs/operational.md,
"Learned controllers"; `operational.learned.<algo>.select_every_steps`).

Every `select_every_steps` training steps, and at the end of training, the policy flies
`operational.learned.validation_events` events of stream `operational.learned.validation_seed`
deterministically: a stream of its own, neither the evaluation's (`operational.seed`) nor
the training's (`operational.env.seed`), drawn as the evaluation's events are
(`operational.nominal_miss_sigma_max`). The rule-based controller flies the same events
once. The model kept is the best checkpoint by `rank_key`:

1. it passes issue 18's check against the rule on the validation events
   (`criteria.beats_rule`: lower mean pc_final and no more missed events at no more delta-v, or
   the same risk at half the delta-v, with fewer unnecessary manoeuvres);
2. then the lower mean pc_final (the residual risk, the check's hardest part: a handful of
   unmanoeuvred high-Pc events decide it);
3. then the lower mean delta-v, then the later checkpoint.

Validation does not touch the training's random streams (its events have their own seed,
the policy acts deterministically), so a run with selection trains exactly the weights of a
run without it (tested); only which checkpoint is kept differs.
"""

from __future__ import annotations

from typing import Any

from satavoid.operational import evaluate as E
from satavoid.operational.criteria import beats_rule, flat_metrics

COLUMNS = ("timesteps", "pc_final_mean", "missed_rate", "unnecessary_rate", "manoeuvre_rate",
           "dv_cmps_mean", "dv_ratio_to_rule", "collisions", "pass", "selected")


def validation_config(params):
    """`params.operational` with the validation stream's seed and number of events."""
    learned = params.operational.learned
    return params.operational.model_copy(update={"seed": int(learned.validation_seed),
                                                 "events": int(learned.validation_events)})


def rank_key(row: dict) -> tuple:
    """Larger is better (the module docstring's order)."""
    return (bool(row["pass"]), -row["pc_final_mean"], -row["dv_cmps_mean"], row["timesteps"])


class Validator:
    """The validation events (generated once, kept in memory: ~25 MB per 1,000), their
    no-burn flights (flown once) and the rule's metrics on them; `__call__(model,
    timesteps)` scores one checkpoint."""

    def __init__(self, params, algo: str, fm=None):
        self.params, self.algo, self.fm = params, algo, fm
        self.cfg = validation_config(params)
        self.chunks = list(E.chunks(self.cfg, fm=fm))
        self.bases = [E.no_burn_flight(ev, self.cfg, fm) for ev in self.chunks]
        self.rule = self._metrics("rule_based", None)
        self.rule_flat = flat_metrics(self.rule, self.rule)

    def _metrics(self, name: str, burns) -> dict:
        learned = {} if burns is None else {name: burns}
        rec = E.evaluate(self.cfg, controllers=(name,), fm=self.fm, learned=learned,
                         events=self.chunks, bases=self.bases)
        return E.metrics(rec, self.cfg, self.cfg.seed)[name]

    def __call__(self, model, timesteps: int) -> dict[str, Any]:
        from satavoid.operational.train import policy_burns

        m = self._metrics(self.algo, lambda ev: policy_burns(model, self.algo, self.params,
                                                             ev, self.fm))
        x = flat_metrics(m, self.rule)
        row = {"timesteps": int(timesteps), **{k: x[k] for k in COLUMNS[1:8]},
               "pass": beats_rule(x, self.rule_flat)["pass"], "selected": False}
        return row


def select(rows: list[dict]) -> int:
    """Index of the best row (`rank_key`)."""
    if not rows:
        raise ValueError("no validated checkpoint to select from")
    return max(range(len(rows)), key=lambda i: rank_key(rows[i]))
