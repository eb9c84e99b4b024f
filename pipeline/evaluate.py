"""Stage evaluate: all controllers on the eval split -> metrics.json, episodes, telemetry."""

import argparse

from satavoid.config import load_params
from satavoid.evaluation.evaluate import run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None)
    ap.add_argument("--no-mlflow", action="store_true")
    args = ap.parse_args()
    run(load_params(args.params), log_mlflow=not args.no_mlflow)


if __name__ == "__main__":
    main()
