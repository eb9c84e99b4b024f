"""Shared test helpers."""

from __future__ import annotations

import copy
import os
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


# --------------------------------------------------------------------------- repo guard
# Tests write to tmp_path only. The pipeline's outputs in the checkout (reports/, data/,
# models/: committed reports and DVC outputs) must come out of a test run untouched; a test
# that writes there (e.g. through a default output path resolved against the working
# directory) fails the session, naming the files.
GUARDED = ("reports", "data", "models")


def _snapshot() -> dict[str, int]:
    out = {}
    for top in GUARDED:
        for dirpath, _, files in os.walk(Path(REPO_ROOT) / top):
            for f in files:
                q = Path(dirpath) / f
                try:
                    out[str(q)] = q.stat().st_mtime_ns
                except FileNotFoundError:
                    pass
    return out


def pytest_sessionstart(session):
    session.config._satavoid_repo = _snapshot()


def pytest_sessionfinish(session, exitstatus):
    before = getattr(session.config, "_satavoid_repo", None)
    if before is None:
        return
    after = _snapshot()
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    if changed:
        print(f"\nFAIL: the tests changed {len(changed)} file(s) of the checkout (tests must "
              "write to tmp_path only): " + ", ".join(changed[:10]))
        session.exitstatus = 1
