"""DVC stage fetch_tle: `satavoid fetch-tle` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["fetch-tle", *sys.argv[1:]]))
