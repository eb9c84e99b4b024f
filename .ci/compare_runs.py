"""Compare two pipeline runs: byte-identical metrics (paper, operational, robustness
profiles) and blueprints, equal telemetry."""

import sys
from pathlib import Path

import pyarrow.dataset as ds


def main(a: Path, b: Path) -> int:
    bad = []
    files = ["reports/metrics.json", "reports/operational/metrics.json",
             "reports/robustness/metrics.json"] + sorted(
        str(p.relative_to(a)) for p in (a / "data/blueprints").glob("*"))
    for rel in files:
        if (a / rel).read_bytes() != (b / rel).read_bytes():
            bad.append(rel)
    ta = ds.dataset(a / "data/telemetry", partitioning="hive").to_table()
    tb = ds.dataset(b / "data/telemetry", partitioning="hive").to_table()
    keys = [("controller", "ascending"), ("episode", "ascending"), ("step", "ascending")]
    if not ta.sort_by(keys).equals(tb.sort_by(keys)):
        bad.append("data/telemetry")
    if bad:
        print("FAIL: runs differ in", ", ".join(bad))
        return 1
    print(f"identical: {len(files)} files byte for byte, telemetry {ta.num_rows} rows equal")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
