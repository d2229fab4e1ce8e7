"""``targetmotion plan`` and ``targetmotion serve``."""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

from fem.cli import load_record_file, record_flags
from fem.io import read_json
from fem.params import PhantomParams

logger = logging.getLogger(__name__)

_PARAM = "params."
EXIT_REFUSED = 3


def target_from_args(args: argparse.Namespace) -> Any:
    """The ``PhantomParams`` (``--params`` and field flags) or ``PhantomEstimate`` (``--elastography``) to plan for."""
    from planner.estimate import PhantomEstimate

    flags = {k[len(_PARAM):]: v for k, v in vars(args).items() if k.startswith(_PARAM) and v is not None}
    if args.elastography:
        if args.params_file:
            raise ValueError("--elastography: give either --params or --elastography, not both")
        known = {"geometry", "support", "gel_modulus_kpa"}
        extra = sorted(set(flags) - known)
        if extra:
            raise ValueError(f"--{extra[0].replace('_', '-')}: with --elastography only --geometry, --support and "
                             "--gel-modulus-kpa may be given (the estimate holds the rest)")
        if not str(args.elastography).endswith(".json"):  # a strain image: run the elastography first
            from elastography.cli import elastography_from_args

            result = elastography_from_args(args.elastography, args, **flags)
            logger.info("elastography of %s:\n%s", args.elastography, result.segmentation.summary())
            return result.estimate
        try:
            doc = read_json(args.elastography)
        except OSError as exc:
            raise ValueError(f"--elastography: cannot read {args.elastography}: {exc.strerror or exc}") from None
        if not isinstance(doc, dict):
            raise ValueError(f"--elastography {args.elastography}: expected a JSON object, got {type(doc).__name__}")
        est = PhantomEstimate.from_dict(doc.get("estimate", doc))
        return est.__class__.from_dict({**est.to_dict(), **flags}) if flags else est
    return PhantomParams.from_dict({**load_record_file(args.params_file, "params", "--params"), **flags})


def _plan(args: argparse.Namespace) -> int:
    from planner.plan import Planner

    target = target_from_args(args)
    planner = Planner.load(args.model)
    result = planner.plan(target, args.indentation_mm, tolerance_mm=args.tolerance_mm, samples=args.samples, seed=args.seed)
    print(result.to_json() if args.json else result.summary())
    return 0 if result.ok or not args.strict else EXIT_REFUSED


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from planner.api import create_app

    import torch

    torch.set_num_threads(args.threads)  # plans are small batches: one thread answers them fastest
    app = create_app(args.model)  # loads the model now: a bad model fails here, before the port opens
    if args.openapi:
        from fem.io import atomic_write_text

        atomic_write_text(args.openapi, json.dumps(app.openapi(), indent=1, sort_keys=True) + "\n")
        print(f"OpenAPI schema: {args.openapi}")
        return 0
    logger.info("serving %s on http://%s:%d (OpenAPI at /openapi.json)", app.state.planner.version, args.host, args.port)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, access_log=args.access_log, workers=1)
    return 0


def register(subparsers: Any) -> None:
    from planner import demo
    from planner.plan import DEFAULT_INDENTATION_MM, DEFAULT_TOLERANCE_MM

    demo.register(subparsers)

    pl = subparsers.add_parser("plan", help="predict target motion and propose the insertion offset (surrogate, milliseconds)")
    inputs = pl.add_argument_group("inputs")
    inputs.add_argument("--params", dest="params_file", metavar="P.json", help="PhantomParams as JSON (fields omitted take the defaults)")
    inputs.add_argument("--elastography", metavar="FILE",
                        help="a strain image (.npz/.npy/.csv/DICOM: run the elastography on it) or a PhantomEstimate "
                             "JSON (targetmotion elastography --out)")
    inputs.add_argument("--pixel-spacing", nargs=2, type=float, metavar=("AXIAL_MM", "LATERAL_MM"),
                        help="the strain image's pixel spacing, where its file does not carry it")
    inputs.add_argument("--indentor-x-mm", dest="setup.indentor_x_mm", type=float, metavar="MM",
                        help="with a strain image: the insertion axis's lateral position in it (default 0, its middle)")
    record_flags(pl.add_argument_group("phantom (PhantomParams fields)"), PhantomParams, _PARAM)
    opts = pl.add_argument_group("planning")
    opts.add_argument("--indentation-mm", type=float, default=DEFAULT_INDENTATION_MM,
                      help=f"skin indentation before the needle punctures (default {DEFAULT_INDENTATION_MM:g})")
    opts.add_argument("--tolerance-mm", type=float, default=DEFAULT_TOLERANCE_MM,
                      help=f"refuse when the residual-miss bound exceeds this (default {DEFAULT_TOLERANCE_MM:g})")
    opts.add_argument("--samples", type=int, default=256, help="draws of an uncertain (elastography) input (default 256)")
    opts.add_argument("--seed", type=int, default=0)
    opts.add_argument("--model", default="champion", help="'champion' (registry alias, else the committed copy) or a model directory")
    opts.add_argument("--strict", action="store_true", help=f"exit with code {EXIT_REFUSED} when the plan is refused")
    pl.add_argument("--json", action="store_true", help="print the Plan record as JSON")
    pl.set_defaults(func=_plan)

    sv = subparsers.add_parser("serve", help="the HTTP API (FastAPI under uvicorn): /v1/predict, /v1/plan, /v1/model, /v1/health")
    sv.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1, this machine only)")
    sv.add_argument("--port", type=int, default=8000)
    sv.add_argument("--model", default="champion", help="'champion' or a model directory, loaded once at start")
    sv.add_argument("--log-level", default="warning", choices=("critical", "error", "warning", "info", "debug"))
    sv.add_argument("--access-log", action="store_true")
    sv.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    sv.add_argument("--openapi", metavar="PATH", help="write the OpenAPI schema to PATH and exit (planner/openapi.json is the committed one)")
    sv.set_defaults(func=_serve)
