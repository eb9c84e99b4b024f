"""The params overlays at the top of the repo (params-*.yaml, applied with `satavoid
apply-profile`) are valid on params.yaml and say what their comments say."""

from __future__ import annotations

from pathlib import Path

import pytest

from satavoid.cli import merge
from satavoid.config import parse_params, read_yaml
from satavoid.evaluation.robustness import overrides_flat

ROOT = Path(__file__).resolve().parents[1]
OVERLAYS = sorted(p.name for p in ROOT.glob("params-*.yaml"))


def _within(want, got) -> bool:
    """want (from YAML) is got's value, or, for mappings, a part of it (the model fills in
    the keys an overlay leaves out, e.g. a curriculum stage's defaults)."""
    if isinstance(want, dict):
        return isinstance(got, dict) and all(k in got and _within(v, got[k])
                                             for k, v in want.items())
    if isinstance(want, list):
        return (isinstance(got, (list, tuple)) and len(got) == len(want)
                and all(_within(w, g) for w, g in zip(want, got)))
    return want == got


@pytest.mark.parametrize("name", OVERLAYS)
def test_overlay_applies_to_params_and_every_key_lands(name):
    overlay = read_yaml(ROOT / name)
    flat = parse_params(merge(read_yaml(ROOT / "params.yaml"), overlay)).flat()
    for key, value in overrides_flat(overlay).items():
        assert key in flat and _within(value, flat[key]), f"{name}: {key} = {value!r} did not land"


def test_dqn_scaled_overlay_is_every_reward_weight_times_a_tenth():
    base = parse_params(read_yaml(ROOT / "params.yaml"))
    scaled = parse_params(merge(read_yaml(ROOT / "params.yaml"),
                                read_yaml(ROOT / "params-operational-dqn-scaled.yaml")))
    b, s = base.operational.env.model_dump(), scaled.operational.env.model_dump()
    weights = {k for k in b if k.startswith("w_")}
    assert weights == {"w_risk", "w_missed", "w_dv_per_cmps", "w_manoeuvre", "w_collision",
                       "w_box", "w_unnecessary"}
    for k in weights:
        assert s[k] == pytest.approx(0.1 * b[k], rel=1e-12), k
    # nothing else differs, anywhere
    rest_b = {k: v for k, v in base.flat().items() if not k.startswith("operational.env.w_")}
    rest_s = {k: v for k, v in scaled.flat().items() if not k.startswith("operational.env.w_")}
    assert rest_b == rest_s
