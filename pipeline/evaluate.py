"""DVC stage evaluate: `satavoid evaluate` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["evaluate", *sys.argv[1:]]))
