"""CI only (.ci/repro_check.sh puts this folder on PYTHONPATH for smoke run a): when
$SATAVOID_MODULES_LOG is set, a `python pipeline/<stage>.py ...` process writes, at exit,
its argv and the files of the satavoid modules it loaded into that folder, for
.ci/check_deps.py to hold against dvc.yaml's deps. Any other process (dvc itself) writes
nothing. Not part of the package; nothing here changes what a stage computes."""

import atexit
import json
import os
import sys


def _record() -> None:
    log = os.environ.get("SATAVOID_MODULES_LOG")
    argv = list(sys.argv)
    if not log or not argv or not argv[0].replace(os.sep, "/").startswith("pipeline/"):
        return
    files = sorted({m.__file__ for n, m in list(sys.modules.items())
                    if n.split(".")[0] == "satavoid" and getattr(m, "__file__", None)})
    rec = {"argv": argv, "cwd": os.getcwd(), "modules": files}
    path = os.path.join(log, f"{os.getpid()}.json")
    with open(path + ".tmp", "w") as f:
        json.dump(rec, f)
    os.replace(path + ".tmp", path)


atexit.register(_record)
