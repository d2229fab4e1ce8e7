"""``targetmotion compare``: the model against a measurement file."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from fem.io import dumps_json

logger = logging.getLogger(__name__)

DEFAULT_OUT = Path("runs") / "reports" / "compare"


def _compare(args: argparse.Namespace) -> int:
    from fem.cli import load_record_file
    from fem.params import ModelConfig, PhantomParams
    from validation.compare import compare
    from validation.measurements import read_measurements
    from validation.predict import Predictor
    from validation.report import log_comparison, write_report

    df = read_measurements(args.measurements)
    config = ModelConfig.from_dict(load_record_file(args.config, "config", "--config"))
    base = PhantomParams.from_dict(load_record_file(args.params, "params", "--params"))
    predictor = Predictor(config=config, kind=args.model, cache=None if args.no_cache else Path(args.cache),
                          surrogate_ref=args.surrogate)
    result = compare(df, predictor, base, sigma_mm=args.sigma_mm)
    made = write_report(result, args.out, title=f"Model against {Path(args.measurements).name}")
    if not args.no_mlflow:
        run_id = log_comparison(result, made, args.experiment, run_name=f"compare {Path(args.measurements).name}")
        logger.info("MLflow run %s in experiment %r", run_id, args.experiment)
    logger.info("report: %s", made["html"])
    print(dumps_json(result.to_dict()) if args.json else result.summary())
    return 0


def register(subparsers: Any) -> None:
    from validation.predict import DEFAULT_CACHE, MODEL_KINDS

    cp = subparsers.add_parser("compare", help="the model against measurements: errors, lack of fit, where it fails")
    cp.add_argument("--measurements", required=True, metavar="M.csv", help="a measurement file (CSV or Parquet)")
    cp.add_argument("--config", metavar="C.json", help="ModelConfig (effects, mesh, friction); default the paper's model")
    cp.add_argument("--params", metavar="P.json", help="the phantom's parameters where the file's columns do not give them")
    cp.add_argument("--model", choices=MODEL_KINDS, default="auto",
                    help="fe, surrogate, or auto: the surrogate where it covers a condition, else FE (default)")
    cp.add_argument("--surrogate", default="champion", help="the surrogate to use ('champion' or a model directory)")
    cp.add_argument("--sigma-mm", type=float, help="measurement uncertainty for conditions with one repeat and no sigma_mm")
    cp.add_argument("--out", default=str(DEFAULT_OUT), help=f"report directory (default {DEFAULT_OUT})")
    cp.add_argument("--cache", default=str(DEFAULT_CACHE), help=f"store of FE runs, reused across comparisons (default {DEFAULT_CACHE})")
    cp.add_argument("--no-cache", action="store_true")
    cp.add_argument("--experiment", default="validation", help="MLflow experiment (default 'validation')")
    cp.add_argument("--no-mlflow", action="store_true")
    cp.add_argument("--json", action="store_true")
    cp.set_defaults(func=_compare)
