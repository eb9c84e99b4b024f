"""Issue 18's operational check: a learned controller against the rule-based one.

One controller's `operational.evaluate.metrics` entry becomes the flat numbers the check
reads (`flat_metrics`); `beats_rule` judges them against the rule's. The seed study
(`operational.seeds`) reports the check per seed, and checkpoint selection
(`operational.selection`) ranks checkpoints by it. It lives on its own so that neither
imports the other: a change to the seed study's statistics or tables is not a change to
what the training keeps.
"""

from __future__ import annotations


def flat_metrics(m: dict, rule: dict) -> dict:
    """The check's numbers of one controller's `evaluate.metrics` entry."""
    out = {
        "pc_final_mean": m["pc_final_mean"]["mean"],
        "missed_rate": m["missed_events"]["rate"],
        "unnecessary_rate": m["unnecessary_manoeuvres"]["rate"],
        "manoeuvre_rate": m["manoeuvre_rate"]["rate"],
        "dv_cmps_mean": m["dv_cmps"]["mean"],
        "dv_ratio_to_oracle": (m.get("dv_ratio_to_oracle") or {}).get("ratio"),
        "collisions": m["collisions"]["count"],
    }
    out["dv_ratio_to_rule"] = out["dv_cmps_mean"] / max(rule["dv_cmps"]["mean"], 1e-300)
    return out


def beats_rule(x: dict, r: dict) -> dict:
    """Issue 18's operational check of one model x against the rule r (flat metrics): lower
    residual risk (lower mean pc_final and no more missed events) at no more delta-v, or the
    same mean pc_final at half the delta-v; and fewer unnecessary manoeuvres."""
    risk = (x["pc_final_mean"] < r["pc_final_mean"]) and (x["missed_rate"] <= r["missed_rate"])
    same_risk = x["pc_final_mean"] <= r["pc_final_mean"] * 1.0001
    fewer = x["unnecessary_rate"] < r["unnecessary_rate"]
    no_more_dv = x["dv_cmps_mean"] <= r["dv_cmps_mean"]
    half_dv = x["dv_cmps_mean"] <= 0.5 * r["dv_cmps_mean"]
    ok = ((risk and no_more_dv) or (same_risk and half_dv)) and fewer
    return {
        "lower_risk": bool(risk),
        "no_more_dv": bool(no_more_dv),
        "half_dv_same_risk": bool(same_risk and half_dv),
        "fewer_unnecessary": bool(fewer),
        "pass": bool(ok),
    }
