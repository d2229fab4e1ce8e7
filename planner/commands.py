"""``targetmotion plan`` and ``targetmotion serve``."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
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
        known = {"geometry", "support", "gel_modulus_kpa", "support_removed_fraction"}
        extra = sorted(set(flags) - known)
        if extra:
            raise ValueError(f"--{extra[0].replace('_', '-')}: with --elastography only --geometry, --support, "
                             "--support-removed-fraction and --gel-modulus-kpa may be given (the estimate holds the rest)")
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
        return est.__class__.from_dict({**est.to_dict(), **flags, **_priors(args)}) if flags or _priors(args) else est
    params = PhantomParams.from_dict({**load_record_file(args.params_file, "params", "--params"), **flags})
    priors = _priors(args)
    return PhantomEstimate.from_params(params, **priors) if priors else params


_PRIORS = ("friction", "friction_sd", "support_edge_sd_mm")


def _priors(args: argparse.Namespace) -> dict[str, float]:
    """The prior flags given (``--friction``, ``--friction-sd``, ``--support-edge-sd-mm``)."""
    return {k: getattr(args, k) for k in _PRIORS if getattr(args, k, None) is not None}


def _plan(args: argparse.Namespace) -> int:
    from planner.planning import Planner

    target = target_from_args(args)
    planner = Planner.load(args.model)
    result = planner.plan(target, args.indentation_mm, tolerance_mm=args.tolerance_mm, samples=args.samples, seed=args.seed,
                          measurements=args.measurements, force_sigma_n=args.force_sigma_n, sigma_mm=args.sigma_mm)
    print(result.to_json() if args.json else result.summary())
    return 0 if result.ok else EXIT_REFUSED


def _predict(args: argparse.Namespace) -> int:
    from planner.planning import Planner

    flags = {k[len(_PARAM):]: v for k, v in vars(args).items() if k.startswith(_PARAM) and v is not None}
    params = PhantomParams.from_dict({**load_record_file(args.params_file, "params", "--params"), **flags})
    out = Planner.load(args.model).predict(params, args.indentation_mm, friction=args.friction)
    if args.json:
        print(json.dumps({"params": params.to_dict(), **out}))
        return 0
    u, v, _ = out["displacement_mm"]
    pct = f"{100 * out['level']:.0f} %"
    print(f"target motion  {out['motion_mm']:.3f} mm at {out['indentation_mm']:g} mm indentation, friction {out['friction']:g} ({pct} interval "
          f"{out['motion_lo_mm']:.3f}-{out['motion_hi_mm']:.3f}); lateral {u:+.3f}, axial {v:+.3f} mm\n"
          f"force          {out['force_n']:.3f} N ({pct} interval {out['force_lo_n']:.3f}-{out['force_hi_n']:.3f})\n"
          f"model          {out['model_version']}"
          + "".join(f"\n  outside the trained space: {r}" for r in out["reasons"]))
    return 0


TOKEN_ENV = "TARGETMOTION_TOKEN"
TOKEN_FILE = "server-token"
"""The access token of a server open beyond this machine: ``$TARGETMOTION_TOKEN``, else this file in the state home
(made, readable by its owner only, the first time such a server starts)."""


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a host name: it may resolve beyond this machine


def server_token(host: str) -> tuple[str | None, str]:
    """The token a server on ``host`` asks for (None on loopback) and where it comes from."""
    import os
    import secrets
    import time

    from fem.paths import home_path

    if is_loopback(host):
        return None, ""
    given = os.environ.get(TOKEN_ENV, "").strip()
    if given:
        return given, f"${TOKEN_ENV}"
    path = home_path(TOKEN_FILE)
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        try:  # created readable by its owner only from the start
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:  # a server starting meanwhile made it first: read that one
            time.sleep(0.2)
        else:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(secrets.token_urlsafe(24) + "\n")
            return path.read_text(encoding="utf-8").strip(), f"{path} (new)"
    text = path.read_text(encoding="utf-8").strip()
    if not text:
        raise ValueError(f"{path}: the access token file is empty; delete it (a new one is made) or set ${TOKEN_ENV}")
    return text, str(path)


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from planner.api import create_app

    from threadpoolctl import threadpool_limits

    threadpool_limits(args.threads)  # plans are small batches: one BLAS thread answers them fastest
    if args.openapi and Path(args.openapi).is_dir():
        raise ValueError(f"--openapi {args.openapi}: is a directory; give the path of the JSON file to write")
    if args.rate_limit < 0:
        raise ValueError(f"--rate-limit: got {args.rate_limit:g}; allowed: requests a second >= 0 (0: no limit)")
    if args.plan_workers < 0:
        raise ValueError(f"--plan-workers: got {args.plan_workers}; allowed: a number of processes >= 0")
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port: got {args.port}; allowed: 0 to 65535")
    token, source = (None, "") if args.openapi else server_token(args.host)
    # Loads the model now: a bad model fails here, before the port opens.
    app = create_app(args.model, rate_limit=args.rate_limit, plan_workers=args.plan_workers, token=token)
    if args.openapi:
        from fem.io import atomic_write_text

        atomic_write_text(args.openapi, json.dumps(app.openapi(), indent=1, sort_keys=True) + "\n")
        print(f"OpenAPI schema: {args.openapi}")
        return 0
    shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else f"[{args.host}]" if ":" in args.host else args.host
    print(f"planning station: http://{shown}:{args.port}/  (API: /v1/..., docs: /docs; model {app.state.planner.version})",
          flush=True)
    if token:
        print(f"open beyond this machine ({args.host}): every API request needs the access token from {source}; "
              "the page asks for it once", flush=True)
    if getattr(args, "open", False):
        import webbrowser

        webbrowser.open(f"http://{shown}:{args.port}/")
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, access_log=args.access_log, workers=1)
    return 0


def _server_options(sv: argparse.ArgumentParser, model_choices: str) -> None:
    sv.add_argument("--host", default="127.0.0.1",
                    help="bind address (default 127.0.0.1, this machine only; any other asks every API request for a token)")
    sv.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    sv.add_argument("--model", default="champion", metavar="MODEL", help=f"{model_choices}, loaded once at start (default champion)")
    sv.add_argument("--log-level", default="warning", choices=("critical", "error", "warning", "info", "debug"),
                    help="uvicorn's log level (default warning)")
    sv.add_argument("--access-log", action="store_true", help="log every request")
    sv.add_argument("--threads", type=int, default=1, metavar="N", help="BLAS threads for the surrogate (default 1)")
    sv.add_argument("--plan-workers", type=int, default=2, metavar="N",
                    help="processes for plans of 1024 draws or more and plans with a test push, so they never hold up the rest (default 2; 0: threads)")
    sv.add_argument("--rate-limit", type=float, default=0.0, metavar="PER_S",
                    help="most requests a second from one client address, the rest answered 429 (default 0: no limit)")


def register(subparsers: Any) -> None:
    from planner import demo
    from planner.estimate import PRIOR_FRICTION, PRIOR_FRICTION_SD, PRIOR_SUPPORT_EDGE_SD_MM
    from planner.planning import DEFAULT_INDENTATION_MM, DEFAULT_TOLERANCE_MM, MIN_SAMPLES
    from surrogate.features import BONDED_AS, DEFAULT_FRICTION as PAPER_FRICTION
    from surrogate.registry import MODEL_CHOICES

    demo.register(subparsers)

    pl = subparsers.add_parser(
        "plan", help="predict target motion and propose the insertion offset (surrogate, milliseconds)",
        description="Predict where the target moves when the needle indents the skin, and the aim that compensates "
                    f"it. Exit code 0 for a plan, {EXIT_REFUSED} for a refused one (printed with its reasons and no aim), "
                    "2 for bad input.")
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
    pri = pl.add_argument_group("contact and support (priors: docs/reference/priors.md)")
    pri.add_argument("--friction", type=float, metavar="MU",
                     help=f"Coulomb coefficient between indentor and skin, 0 to {BONDED_AS:g} (= bonded) (default prior mean {PRIOR_FRICTION:g})")
    pri.add_argument("--friction-sd", type=float, metavar="SD",
                     help=f"its standard deviation; 0: known exactly (default {PRIOR_FRICTION_SD:g})")
    pri.add_argument("--support-edge-sd-mm", type=float, metavar="MM",
                     help=f"with partial support: how well you know where the back support ends, in mm (default {PRIOR_SUPPORT_EDGE_SD_MM:g}; 0: exactly)")
    pri.add_argument("--measurements", metavar="M.csv",
                     help="a test push (measurement file: indentation_mm with force_n and/or target_u_mm, target_v_mm; "
                          "entry_mm, default the naive entry) that narrows the friction and support before planning")
    pri.add_argument("--force-sigma-n", type=float, metavar="N",
                     help="standard uncertainty of one force reading, where the file has no force_sigma_n column")
    pri.add_argument("--sigma-mm", type=float, metavar="MM",
                     help="standard uncertainty of one tracked position, where the file has no sigma_mm column")
    opts = pl.add_argument_group("planning")
    opts.add_argument("--indentation-mm", type=float, default=DEFAULT_INDENTATION_MM,
                      help=f"skin indentation before the needle punctures (default {DEFAULT_INDENTATION_MM:g})")
    opts.add_argument("--tolerance-mm", type=float, default=DEFAULT_TOLERANCE_MM,
                      help=f"refuse when the residual-miss bound exceeds this (default {DEFAULT_TOLERANCE_MM:g})")
    opts.add_argument("--samples", type=int, default=256, metavar="N",
                      help=f"draws of the uncertain inputs, at least {MIN_SAMPLES} (default 256)")
    opts.add_argument("--seed", type=int, default=0, metavar="S", help="seed of those draws (default 0)")
    opts.add_argument("--model", default="champion", metavar="MODEL", help=f"{MODEL_CHOICES} (default champion)")
    pl.add_argument("--json", action="store_true", help="print the Plan record as JSON")
    pl.set_defaults(func=_plan)

    pr = subparsers.add_parser("predict", help="target motion and force for one phantom and depth (surrogate, milliseconds)",
                               description="The surrogate's prediction for one phantom, with the needle entering at "
                                           "entry_mm from the reference line (offset_mm is the target's position).")
    pr.add_argument("--params", dest="params_file", metavar="P.json", help="PhantomParams as JSON (fields omitted take the defaults)")
    record_flags(pr.add_argument_group("phantom (PhantomParams fields)"), PhantomParams, _PARAM)
    pr.add_argument("--indentation-mm", type=float, default=DEFAULT_INDENTATION_MM, metavar="MM",
                    help=f"skin indentation (default {DEFAULT_INDENTATION_MM:g})")
    pr.add_argument("--friction", type=float, default=PAPER_FRICTION, metavar="MU",
                    help=f"Coulomb coefficient between indentor and skin, 0 to {BONDED_AS:g} (= bonded) (default the paper's {PAPER_FRICTION:g})")
    pr.add_argument("--model", default="champion", metavar="MODEL", help=f"{MODEL_CHOICES} (default champion)")
    pr.add_argument("--json", action="store_true", help="print one JSON object")
    pr.set_defaults(func=_predict)

    sv = subparsers.add_parser("serve", help="the HTTP API (FastAPI under uvicorn) and the planning page at /",
                               description="The HTTP API (/v1/plan, /v1/predict, /v1/estimate, ...; docs at /docs) and the "
                                           f"planning station at /. On an address other than loopback every API request "
                                           f"needs an access token (${TOKEN_ENV}, else the state home's {TOKEN_FILE}).")
    _server_options(sv, MODEL_CHOICES)
    sv.add_argument("--openapi", metavar="PATH", help="write the OpenAPI schema to PATH and exit (planner/openapi.json is the committed one)")
    sv.set_defaults(func=_serve)

    st = subparsers.add_parser("station", help="the planning station: start the server, print its address, open the page",
                               description="Starts `targetmotion serve` and opens the planning page in the browser "
                                           "(--no-open: only print its address).")
    _server_options(st, MODEL_CHOICES)
    st.add_argument("--no-open", dest="open", action="store_false", help="do not open a browser; only print the address")
    st.set_defaults(func=_serve, openapi=None, open=True)
