"""data/blueprints/: one Parquet file per split plus a manifest (stage build_blueprints)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

from satavoid.config import Params
from satavoid.scenario.blueprint import SCHEMA_VERSION, BlueprintError, read_parquet, write_parquet
from satavoid.scenario.generator import SPLITS, ScenarioGenerator

# The params the blueprints depend on: the build_blueprints stage's `params:` in dvc.yaml.
BLUEPRINT_PARAM_KEYS = ("seed", "physics", "scenario", "env.max_steps", "env.obs_debris")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def build_all(params: Params, out_dir: str | Path, progress: bool = True) -> dict:
    """Build every split into a temp folder, then swap it in (no partial output)."""
    out = Path(out_dir)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    gen = ScenarioGenerator(params)
    manifest = {"schema_version": SCHEMA_VERSION, "params_hash": params.hash(BLUEPRINT_PARAM_KEYS),
                "source": params.scenario.source, "splits": {}}
    for split in SPLITS:
        bps = gen.build_split(split, progress=progress)
        path = tmp / f"{split}.parquet"
        write_parquet(bps, path)
        manifest["splits"][split] = {
            "seed": gen.split_seed(split),
            "episodes": len(bps),
            "collision_course": int(sum(bp.collision_course for bp in bps)),
            "file": path.name,
            "sha256": _sha256(path),
        }
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return manifest


def load_split(params: Params, split: str, blueprint_dir: str | Path | None = None,
               limit: int | None = None):
    """Read a built split, checking the manifest's schema version first."""
    d = Path(blueprint_dir or params.scenario.out_dir)
    man = d / "manifest.json"
    if not man.exists():
        raise FileNotFoundError(f"{man} not found; build the blueprints with "
                                "`dvc repro build_blueprints`")
    m = json.loads(man.read_text())
    if int(m.get("schema_version", -1)) != SCHEMA_VERSION:
        raise BlueprintError(f"{d}: blueprint schema version {m.get('schema_version')}, this "
                             f"code reads {SCHEMA_VERSION}; run `dvc repro build_blueprints`")
    return read_parquet(d / f"{split}.parquet", limit=limit)
