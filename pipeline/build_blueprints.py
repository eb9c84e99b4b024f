"""Stage build_blueprints: seeded train / validation / eval splits -> data/blueprints/."""

import argparse

from satavoid.config import load_params
from satavoid.scenario.store import build_all


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    params = load_params(args.params)
    man = build_all(params, params.path(args.out or params.scenario.out_dir))
    for split, s in man["splits"].items():
        print(f"{split}: {s['episodes']} episodes ({s['collision_course']} on a collision "
              f"course), sha256 {s['sha256'][:12]}")


if __name__ == "__main__":
    main()
