"""Fail when the committed dvc.lock does not match the code and params of this checkout.

Run in a fresh clone (no DVC outputs: data deps show as "deleted", outs as "not in cache";
those are expected). Any code dependency or param reported as changed means dvc.lock is
stale, or something the tests wrote (bytecode, numba caches) entered a dependency hash: the
next `dvc repro` would re-run stages for nothing.
"""

import json
import subprocess
import sys

out = subprocess.run(["dvc", "status", "--json"], capture_output=True, text=True, check=True)
status = json.loads(out.stdout or "{}")
bad = []
for stage, changes in status.items():
    for change in changes:
        if not isinstance(change, dict):
            bad.append(f"{stage}: {change}")
            continue
        for path, what in change.get("changed deps", {}).items():
            if isinstance(what, dict):  # params file: {key: state}
                bad.extend(f"{stage}: param {k} {v}" for k, v in what.items())
            elif what != "deleted" or not path.startswith(("data/", "models/", "reports/")):
                bad.append(f"{stage}: dependency {path} {what}")
if bad:
    print("FAIL: dvc.lock does not match this checkout:\n  " + "\n  ".join(bad))
    sys.exit(1)
print(f"dvc.lock matches the code and params ({len(status)} stages checked)")
