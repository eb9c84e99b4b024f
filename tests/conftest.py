"""Shared test helpers."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from satavoid.config import REPO_ROOT, Params, parse_params

SNAPSHOT_DIR = Path(REPO_ROOT).parent / "shared" / "data" / "celestrak-2024-12-03"


def deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def make_params(overrides: dict | None = None) -> Params:
    """Default params with nested overrides, validated like params.yaml."""
    return parse_params(deep_merge(Params().model_dump(mode="json"), overrides or {}))


@pytest.fixture
def params_factory():
    return make_params
