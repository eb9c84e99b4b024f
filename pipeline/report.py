"""DVC stage report: `satavoid report` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["report", *sys.argv[1:]]))
