"""DVC stage train_dqn: `satavoid train-dqn` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-dqn", *sys.argv[1:]]))
