"""DVC stage evaluate_operational: `satavoid operational-eval` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["operational-eval", *sys.argv[1:]]))
