"""DVC stage train_ppo: `satavoid train-ppo` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["train-ppo", *sys.argv[1:]]))
