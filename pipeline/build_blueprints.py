"""DVC stage build_blueprints: `satavoid build-blueprints` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["build-blueprints", *sys.argv[1:]]))
