"""data/blueprints/: one Parquet file per split plus a manifest (stage build_blueprints).

`load_split` trusts nothing it reads: the manifest's schema version and params hash must
match the code and the params in use, the file's sha256 the manifest's, and every row must
be an episode of the requested split (its seed, indices 0..n-1, the manifest's count) whose
fields are finite, plausible and consistent with the params.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from satavoid.config import Params
from satavoid.scenario.blueprint import (
    SCHEMA_VERSION,
    Blueprint,
    BlueprintError,
    blueprints_from_table,
    read_table,
    write_parquet,
)
from satavoid.scenario.generator import SPLITS, ScenarioGenerator, episode_duration_s

# The params the blueprints depend on: the build_blueprints stage's `params:` in dvc.yaml.
BLUEPRINT_PARAM_KEYS = ("seed", "physics", "scenario", "env.max_steps", "env.obs_debris")

REBUILD = "rebuild the blueprints with `dvc repro build_blueprints`"

# Blueprint fields that copy a scenario param (the env reads them from the blueprint, not
# from the params): a blueprint loaded for a params set must carry the params' values.
PARAM_FIELDS = ("debris_radius_m", "sat_radius_m", "margin_m", "agent_mass_kg", "agent_fuel_kg")


def _sha256(path: Path) -> str:
    with open(path, "rb") as fh:  # streamed: the files can be tens of MB
        return hashlib.file_digest(fh, "sha256").hexdigest()


def build_all(params: Params, out_dir: str | Path | None = None, progress: bool = True) -> dict:
    """Build every split into a temp folder, then swap it in (no partial output).

    `out_dir` (default scenario.out_dir) is taken relative to the params' root."""
    out = params.path(out_dir if out_dir is not None else params.scenario.out_dir)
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


# ---------------------------------------------------------------------- loading
def _read_manifest(man: Path) -> dict:
    if not man.exists():
        raise FileNotFoundError(f"{man} not found; build the blueprints with "
                                "`dvc repro build_blueprints`")
    try:
        m = json.loads(man.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise BlueprintError(f"{man}: not valid JSON ({err}); {REBUILD}") from None
    if not isinstance(m, dict):
        raise BlueprintError(f"{man}: expected a JSON object, found {type(m).__name__}; "
                             f"{REBUILD}")
    if int(m.get("schema_version", -1)) != SCHEMA_VERSION:
        raise BlueprintError(f"{man.parent}: blueprint schema version "
                             f"{m.get('schema_version')}, this code reads {SCHEMA_VERSION}; "
                             "run `dvc repro build_blueprints`")
    return m


def _split_entry(params: Params, man: Path, m: dict, split: str) -> dict:
    """The manifest's entry for `split`, checked against the params in use."""
    splits = m.get("splits")
    if not isinstance(splits, dict):
        raise BlueprintError(f"{man}: no 'splits' mapping; {REBUILD}")
    if split not in splits:
        raise BlueprintError(f"{man}: no split {split!r} (the manifest lists "
                             f"{sorted(splits)}); {REBUILD}")
    want_hash = params.hash(BLUEPRINT_PARAM_KEYS)
    if m.get("params_hash") != want_hash:
        raise BlueprintError(
            f"{man.parent}: these blueprints were built with other params (manifest "
            f"params_hash {m.get('params_hash')!r}, the params in use hash to {want_hash!r} "
            f"over {', '.join(BLUEPRINT_PARAM_KEYS)}); {REBUILD}")
    e = splits[split]
    if not isinstance(e, dict):
        raise BlueprintError(f"{man}: splits.{split} is not a mapping; {REBUILD}")
    need = ("seed", "episodes", "file", "sha256")
    missing = [k for k in need if k not in e]
    if missing:
        raise BlueprintError(f"{man}: splits.{split} lacks {missing}; {REBUILD}")
    for k in ("seed", "episodes"):
        if isinstance(e[k], bool) or not isinstance(e[k], int) or e[k] < 0:
            raise BlueprintError(f"{man}: splits.{split}.{k} = {e[k]!r} is not an integer >= 0")
    name = e["file"]
    if not isinstance(name, str) or Path(name).name != name or name in ("", ".", ".."):
        raise BlueprintError(f"{man}: splits.{split}.file = {name!r} is not a file name in "
                             f"{man.parent}")
    if split in SPLITS:  # the params' own split settings (covered by the hash; clearer here)
        sc = getattr(params.scenario, split)
        for k, want in (("seed", sc.seed), ("episodes", sc.episodes)):
            if e[k] != want:
                raise BlueprintError(f"{man}: splits.{split}.{k} = {e[k]}, the params' "
                                     f"scenario.{split}.{k} is {want}; {REBUILD}")
    return e


def _check_identity(table, path: Path, split: str, e: dict) -> None:
    """Every row is episode i of `split` with the manifest's seed; the counts match."""
    n = table.num_rows
    ids = table.column("blueprint_id").to_pylist()
    for col, want in (("split", split), ("stage", split), ("seed", e["seed"])):
        vals = table.column(col).to_pylist()
        bad = [i for i, v in enumerate(vals) if v != want]
        if bad:
            i = bad[0]
            raise BlueprintError(
                f"{path}: {len(bad)} of {n} rows do not belong to split {split!r} (seed "
                f"{e['seed']}): blueprint {ids[i]} has {col} {vals[i]!r}, expected {want!r}; "
                f"the file is not the {split} split, {REBUILD}")
    if n != e["episodes"]:
        raise BlueprintError(f"{path}: {n} episodes, the manifest lists {e['episodes']} "
                             f"(splits.{split}.episodes); {REBUILD}")
    index = np.asarray(table.column("index").to_numpy())
    bad = np.flatnonzero(index != np.arange(n))
    if len(bad):
        i = int(bad[0])
        raise BlueprintError(f"{path}: row {i} holds episode index {int(index[i])}, expected "
                             f"{i} (the rows must be episodes 0..{n - 1} in order); {REBUILD}")
    if "collision_course" in e:
        course = sum(1 for t in table.column("threat_index").to_pylist() if len(t))
        if course != e["collision_course"]:
            raise BlueprintError(f"{path}: {course} collision-course episodes, the manifest "
                                 f"lists {e['collision_course']} "
                                 f"(splits.{split}.collision_course); {REBUILD}")


def _check_params_fields(bps: list[Blueprint], path: Path, params: Params) -> None:
    sc = params.scenario
    for bp in bps:
        for f in PARAM_FIELDS:
            found, want = getattr(bp, f), float(getattr(sc, f))
            if found != want:
                raise BlueprintError(
                    f"{path}: blueprint {bp.blueprint_id}: {f} = {found!r}, the params' "
                    f"scenario.{f} is {want!r} (the env uses the blueprint's value); {REBUILD}")


def load_split(params: Params, split: str, blueprint_dir: str | Path | None = None,
               limit: int | None = None) -> list[Blueprint]:
    """The first `limit` blueprints (all with None) of a built split, after checking the
    whole split against its manifest and the params in use (module docstring).

    `blueprint_dir` (default scenario.out_dir) is taken relative to the params' root. Every
    problem is a BlueprintError naming the file and what differs."""
    d = params.path(blueprint_dir if blueprint_dir is not None else params.scenario.out_dir)
    man = d / "manifest.json"
    m = _read_manifest(man)
    e = _split_entry(params, man, m, split)
    path = d / e["file"]
    if not path.exists():
        raise FileNotFoundError(f"blueprint file {path} (listed in {man}) not found; build "
                                "it with `dvc repro build_blueprints`")
    sha = _sha256(path)
    if sha != e["sha256"]:
        raise BlueprintError(f"{path}: sha256 {sha}, the manifest ({man.name}) records "
                             f"{e['sha256']}: the file changed after it was built; {REBUILD} "
                             "(or `dvc checkout`)")
    table = read_table(path)
    _check_identity(table, path, split, e)
    bps = blueprints_from_table(table, path, obs_capacity=params.env.obs_debris,
                                horizon_s=episode_duration_s(params))
    _check_params_fields(bps, path, params)
    if limit is not None:
        if limit < 0:
            raise ValueError(f"limit must be >= 0 (got {limit})")
        bps = bps[:limit]
    return bps
