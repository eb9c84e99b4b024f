"""Stage report: tables, figures, dvc plot series and reports/README.md from the eval outputs."""

import argparse
import logging

from satavoid.config import load_params
from satavoid.reporting.report import run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--params", default=None)
    ap.add_argument("--no-mlflow", action="store_true",
                    help="do not attach the report to the evaluate stage's MLflow run")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    result = run(load_params(args.params),
                 mlflow_run_file=None if args.no_mlflow else "reports/mlflow_eval_run.json")
    print(f"report: {result.readme} ({len(result.tables)} tables, {len(result.figures)} "
          f"figures, {len(result.notes)} notes, mlflow={'yes' if result.mlflow_logged else 'no'})")


if __name__ == "__main__":
    main()
