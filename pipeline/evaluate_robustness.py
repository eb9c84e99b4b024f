"""DVC stage evaluate_robustness: `satavoid evaluate-robustness` (satavoid.cli), as there."""

import sys

from satavoid.cli import main

if __name__ == "__main__":
    sys.exit(main(["evaluate-robustness", *sys.argv[1:]]))
