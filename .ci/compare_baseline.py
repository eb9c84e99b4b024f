"""Print the smoke run's headline metrics beside the recorded smoke baseline.

Informative, not a gate: the baseline was recorded on one machine, and a CPU with other
SIMD kernels may move the last bits of a trained policy. Exits 0 unless a file is missing or
the profiles differ (which would compare one profile with another).
"""

import json
import sys
from pathlib import Path


def main(baseline: Path, run: Path) -> int:
    if not baseline.is_file():
        print(f"no baseline at {baseline}: record one with the smoke profile (README)")
        return 1
    a, b = json.loads(baseline.read_text()), json.loads(run.read_text())
    if set(a) != set(b):
        print(f"FAIL: baseline profiles {sorted(a)} but this run's {sorted(b)}")
        return 1
    same = diff = 0
    for prof in a:
        for ctrl in sorted(set(a[prof]) | set(b[prof])):
            for k in sorted(set(a[prof].get(ctrl, {})) | set(b[prof].get(ctrl, {}))):
                x, y = a[prof].get(ctrl, {}).get(k), b[prof].get(ctrl, {}).get(k)
                if x == y:
                    same += 1
                else:
                    diff += 1
                    print(f"   {prof}.{ctrl}.{k}: baseline {x}, this run {y}")
    print(f"   headline vs baseline: {same} equal, {diff} different")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
