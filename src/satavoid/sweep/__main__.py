"""`python -m satavoid.sweep FILE [options]` is `satavoid sweep FILE [options]` (also before
satavoid.sweep.cli is listed in satavoid.cli.EXTENSION_MODULES)."""

from __future__ import annotations

import sys

import satavoid.sweep.cli  # noqa: F401  (registers `sweep`)
from satavoid.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["sweep", *sys.argv[1:]]))
