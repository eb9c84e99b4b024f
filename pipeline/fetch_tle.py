"""DVC stage fetch_tle: CelesTrak TLE groups -> data/raw/tle (see satavoid.astro.celestrak).

Relative paths in params resolve against the params file's folder (the repo root), from any
working directory: ``python pipeline/fetch_tle.py [--params PATH] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from satavoid.astro.celestrak import fetch_tle_groups
from satavoid.config import load_params


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", type=Path, default=None, help="params.yaml to use")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default tle.out_dir)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    params = load_params(args.params)
    out = params.path(args.out if args.out is not None else params.tle.out_dir)
    manifest = fetch_tle_groups(params.tle, out, root=params.root)

    print(f"fetch_tle: wrote {out}")
    print(f"  {'group':<22} {'source':<10} {'records':>8} {'rejected':>8}  retrieved_utc")
    for group, entry in manifest["groups"].items():
        print(
            f"  {group:<22} {entry['source']:<10} {entry['records']:>8} "
            f"{len(entry['rejected']):>8}  {entry['retrieved_utc']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
