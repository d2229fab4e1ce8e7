"""``targetmotion compare``: the model against a measurement file."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from fem.io import dumps_json

logger = logging.getLogger(__name__)



def _compare(args: argparse.Namespace) -> int:
    from fem.cli import load_record_file
    from fem.params import ModelConfig, PhantomParams
    from validation.compare import compare
    from validation.measurements import read_measurements
    from validation.predict import Predictor
    from validation.report import error_by_version, log_comparison, write_report

    df = read_measurements(args.measurements)
    config = ModelConfig.from_dict(load_record_file(args.config, "config", "--config"))
    base = PhantomParams.from_dict(load_record_file(args.params, "params", "--params"))
    predictor = Predictor(config=config, kind=args.model, cache=None if args.no_cache else Path(args.cache),
                          surrogate_ref=args.surrogate)
    result = compare(df, predictor, base, sigma_mm=args.sigma_mm)
    made = write_report(result, args.out, title=f"Model against {Path(args.measurements).name}")
    if not args.no_mlflow:
        run_id = log_comparison(result, made, args.experiment, run_name=f"compare {Path(args.measurements).name}",
                                step=args.step)
        logger.info("MLflow run %s in experiment %r", run_id, args.experiment)
        falling = error_by_version(args.experiment, result.data_hash, args.out)
        if falling is not None:
            from mlflow.tracking import MlflowClient

            MlflowClient().log_artifact(run_id, str(falling))
            logger.info("error by model version: %s", falling)
    logger.info("report: %s", made["html"])
    print(dumps_json(result.to_dict()) if args.json else result.summary())
    return 0


def _diagnose(args: argparse.Namespace) -> int:
    from fem.cli import load_record_file
    from fem.io import atomic_write_text
    from fem.params import ModelConfig, PhantomParams
    from validation.diagnose import diagnose
    from validation.fitting import NUISANCE
    from validation.measurements import read_measurements

    if args.max_effects < 1:  # before the file is read: a bound no diagnosis can meet
        raise ValueError(f"--max-effects: got {args.max_effects}; allowed: an integer >= 1")
    df = read_measurements(args.measurements)
    config = ModelConfig.from_dict(load_record_file(args.config, "config", "--config"))
    base = PhantomParams.from_dict(load_record_file(args.params, "params", "--params"))
    effects = [e.strip() for e in args.effects.split(",")] if args.effects else None
    result = diagnose(df, config, base, effects=effects, cache=None if args.no_cache else Path(args.cache),
                      sigma_mm=args.sigma_mm, nuisance=() if args.no_refit else NUISANCE,
                      mesh_refinement=None if args.mesh_refinement <= 0 else args.mesh_refinement, workers=args.workers,
                      progress=not args.json, max_effects=args.max_effects)
    doc = result.to_dict()
    if args.apply:
        atomic_write_text(args.apply, dumps_json(result.best_config().to_dict(), indent=1) + "\n")
        doc["applied"] = str(args.apply)
        logger.info("wrote %s: targetmotion compare --measurements %s --config %s", args.apply, args.measurements, args.apply)
    if not args.no_mlflow:
        import mlflow

        from sampling.tracking import experiment

        with mlflow.start_run(experiment_id=experiment(args.experiment), run_name=f"diagnose {Path(args.measurements).name}"):
            mlflow.log_params({"outcome": result.outcome, "best": result.ranking[0].name if result.ranking else "",
                               "model_config": dumps_json(config.to_dict())[:500]})
            mlflow.log_metrics({f"heldout_rmse_mm.{s.name}": s.heldout_rmse_mm for s in result.ranking}
                               | {f"heldout_rms_z.{s.name}": s.heldout_rms_z for s in result.ranking}
                               | {"heldout_rmse_mm.baseline": result.baseline_heldout_rmse_mm,
                                  "heldout_rms_z.baseline": result.baseline_heldout_rms_z})
            mlflow.log_dict(doc, "diagnosis.json")
    print(dumps_json(doc) if args.json else result.summary())
    return 0


def register(subparsers: Any) -> None:
    from fem.paths import home_path
    from validation.predict import MODEL_KINDS, default_cache

    default_out = home_path("reports", "compare")

    cp = subparsers.add_parser("compare", help="the model against measurements: errors, lack of fit, where it fails")
    cp.add_argument("--measurements", required=True, metavar="M.csv", help="a measurement file (CSV or Parquet)")
    cp.add_argument("--config", metavar="C.json", help="ModelConfig (effects, mesh, friction); default the paper's model")
    cp.add_argument("--params", metavar="P.json", help="the phantom's parameters where the file's columns do not give them")
    cp.add_argument("--model", choices=MODEL_KINDS, default="auto",
                    help="fe, surrogate, or auto: the surrogate where it covers a condition, else FE (default)")
    cp.add_argument("--surrogate", default="champion", metavar="MODEL",
                    help="the surrogate to use: 'champion', 'registry' or a model directory (default champion)")
    cp.add_argument("--sigma-mm", type=float, metavar="MM", help="measurement uncertainty for conditions with one repeat and no sigma_mm")
    cp.add_argument("--out", default=str(default_out), metavar="DIR", help="report directory (default reports/compare in the state home)")
    cp.add_argument("--cache", default=str(default_cache()), metavar="DIR",
                    help="store of FE runs, reused across comparisons (default cache/fe in the state home)")
    cp.add_argument("--no-cache", action="store_true", help="run every FE run afresh and store none")
    cp.add_argument("--experiment", default="validation", metavar="NAME", help="MLflow experiment (default 'validation')")
    cp.add_argument("--no-mlflow", action="store_true", help="do not record the comparison in MLflow")
    cp.add_argument("--step", type=int, default=0, metavar="N", help="the model version's step in the MLflow experiment (0: baseline)")
    cp.add_argument("--json", action="store_true", help="print one JSON object")
    cp.set_defaults(func=_compare)

    from validation.diagnose import DIAGNOSIS_REFINEMENT, MAX_EFFECTS

    dg = subparsers.add_parser("diagnose", help="rank the physical effects that could explain the model's errors")
    dg.add_argument("--measurements", required=True, metavar="M.csv", help="a measurement file (CSV or Parquet)")
    dg.add_argument("--config", metavar="C.json", help="the model configuration to start from (default the paper's)")
    dg.add_argument("--params", metavar="P.json", help="the phantom's parameters where the file's columns do not give them")
    dg.add_argument("--effects", metavar="A,B,...", help="comma-separated candidates (default every effect, plug-ins included, that declares a diagnosis "
                    "grid: see targetmotion effects)")
    dg.add_argument("--sigma-mm", type=float, metavar="MM", help="measurement uncertainty for conditions with one repeat and no sigma_mm")
    dg.add_argument("--mesh-refinement", type=float, default=DIAGNOSIS_REFINEMENT, metavar="X",
                    help=f"mesh refinement of the candidates' runs (default {DIAGNOSIS_REFINEMENT}; corrected by the baseline on "
                         "the configuration's mesh; 0: the configuration's own mesh)")
    dg.add_argument("--workers", type=int, default=2, metavar="N", help="processes for the FE runs that do not depend on the data (default 2)")
    dg.add_argument("--no-refit", action="store_true",
                    help="keep the baseline's uncertain parameters (skin modulus and thickness, target depth, support) fixed")
    dg.add_argument("--max-effects", type=int, default=MAX_EFFECTS, metavar="N",
                    help=f"select at most N effects, each sought with the ones before it on (default {MAX_EFFECTS}; 1: the best single one)")
    dg.add_argument("--apply", metavar="OUT.json", help="write the configuration with the selected effects on at their fitted values")
    dg.add_argument("--cache", default=str(default_cache()), metavar="DIR",
                    help="store of FE runs, reused across diagnoses (default cache/fe in the state home)")
    dg.add_argument("--no-cache", action="store_true", help="run every FE run afresh and store none")
    dg.add_argument("--experiment", default="validation", metavar="NAME", help="MLflow experiment (default 'validation')")
    dg.add_argument("--no-mlflow", action="store_true", help="do not record the diagnosis in MLflow")
    dg.add_argument("--json", action="store_true", help="print one JSON object")
    dg.set_defaults(func=_diagnose)
