"""DVC stages train_operational_ppo / train_operational_dqn: `satavoid operational-train
<algo>` (satavoid.cli), options as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["operational-train", *sys.argv[1:]]))
