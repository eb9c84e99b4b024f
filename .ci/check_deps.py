"""Every satavoid module a pipeline stage loaded in the smoke run is one of its dvc.yaml
deps (a file, or inside a listed folder): otherwise an edit to that module would leave the
stage's outputs stale while `dvc repro` calls them up to date. Reads the records that
.ci/modules_probe/sitecustomize.py wrote; fails when a stage has no record (the probe did
not run) or loaded a module outside its deps.

usage: check_deps.py <project clone that ran the DAG> <records folder>"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import yaml


def package_path(file: str) -> str:
    """A loaded module's file as src/satavoid/..., wherever the package was imported from
    (the CI clones share the checkout's editable install)."""
    parts = Path(file).resolve().parts
    i = max(i for i in range(len(parts) - 1) if parts[i] == "src" and parts[i + 1] == "satavoid")
    return "/".join(parts[i:])


def covered(rel: str, deps: list[str]) -> bool:
    return any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in deps)


def main(project: Path, log: Path) -> int:
    stages = yaml.safe_load((project / "dvc.yaml").read_text())["stages"]
    by_cmd = {" ".join(s["cmd"].split()): name for name, s in stages.items()}
    seen: dict[str, set[str]] = {}
    for f in sorted(log.glob("*.json")):
        rec = json.loads(f.read_text())
        cmd = " ".join(["python", *rec["argv"]])
        name = by_cmd.get(cmd)
        if name is None:
            print(f"FAIL: {f.name}: {cmd!r} is no stage's cmd in dvc.yaml")
            return 1
        seen.setdefault(name, set())
        seen[name].update(package_path(m) for m in rec["modules"])
    bad = 0
    for name, s in stages.items():
        if name not in seen:
            print(f"FAIL: no module record from stage {name} (was the probe on PYTHONPATH?)")
            bad += 1
            continue
        missing = sorted(m for m in seen[name] if not covered(m, s.get("deps", [])))
        if missing:
            print(f"FAIL: stage {name} loads modules its dvc.yaml deps do not list: {missing}")
            bad += 1
        else:
            print(f"   {name}: {len(seen[name])} satavoid modules loaded, all in its deps")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
