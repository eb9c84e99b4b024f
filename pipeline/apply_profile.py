"""Deep-merge a profile into params.yaml: `satavoid apply-profile` (satavoid.cli)."""

import sys

from satavoid.cli import main, merge  # noqa: F401  (merge: the deep merge, for callers)

if __name__ == "__main__":
    sys.exit(main(["apply-profile", *sys.argv[1:]]))
