"""The HTTP API: FastAPI, served by uvicorn (``targetmotion serve``).

``POST /v1/predict``, ``POST /v1/plan``, ``GET /v1/model``, ``GET /v1/health``. Request and response models
are generated from the records (``PhantomParams``, ``PhantomEstimate``, ``Plan``) and their ranges, so the
OpenAPI schema, the validation and the records cannot drift apart; whatever the generated models let
through is validated once more by the records themselves (the fit checks: a target inside the phantom),
and their messages come back as field-level 422 errors. NaN, infinities and strings that UTF-8 cannot
carry are refused as 422s whose echo of the input is made JSON-safe. Bodies over ``MAX_BODY_BYTES`` get
413; more than ``rate_limit`` requests a second from one client (when set) get 429; anything unexpected a
JSON 500 without a traceback, on a connection that stays usable. Handlers are plain functions, run on
Starlette's worker threads; plans of ``LARGE_PLAN_DRAWS`` draws or more, and plans narrowed by a test push
(tens of thousands of surrogate rows), go to a pool of worker processes
at a lower scheduling priority, so that neither the GIL nor the CPU queues ``/v1/health`` and small plans
behind them. The interactive docs
(``/docs``, ``/redoc``) are served from assets shipped in a package (fastapi-offline), never from a CDN.
The model is loaded once, at start: a missing or corrupt model makes ``create_app`` fail before a port is
opened.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import threading
import time
import typing
from typing import Any, Literal

from fastapi import FastAPI, Query, Request
from fastapi_offline import FastAPIOffline
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator

from fem.params import GEOMETRIES, PHANTOM_BOUNDS, SUPPORTS, PhantomParams
from planner.estimate import PhantomEstimate
from planner.station import SENSITIVITY_STEPS as _STEPS
from surrogate.features import BONDED_AS, DEFAULT_FRICTION
from planner.planning import DEFAULT_INDENTATION_MM, DEFAULT_TOLERANCE_MM, MIN_SAMPLES, Plan, Planner

logger = logging.getLogger(__name__)

API_VERSION = "1"
LARGE_PLAN_DRAWS = 1024
"""A plan with this many input draws or more (or with a test push) runs in the process pool (``PlanPool``)."""
MAX_BODY_BYTES = 64 * 1024
_FIELD_IN_MESSAGE = re.compile(r"^(?:PhantomParams|PhantomEstimate|plan)\.(\w+):")


def _numeric_fields(record: type, bounds: dict[str, tuple[float, float]], doc: dict[str, str]) -> dict[str, Any]:
    fields: dict[str, Any] = {"schema_version": (Literal[1], Field(1, description="the record's schema version"))}
    hints = typing.get_type_hints(record)
    for f in dataclasses.fields(record):
        kind = hints[f.name]
        if f.name == "geometry":
            fields[f.name] = (Literal[GEOMETRIES], Field(f.default))  # type: ignore[valid-type]
        elif f.name == "support":
            fields[f.name] = (Literal[SUPPORTS], Field(f.default))  # type: ignore[valid-type]
        elif f.name in bounds:
            lo, hi = bounds[f.name]
            fields[f.name] = (kind, Field(f.default, ge=lo, le=hi, description=doc.get(f.name), allow_inf_nan=False))
        else:
            fields[f.name] = (kind, Field(f.default, description=doc.get(f.name)))
    return fields


PhantomParamsModel = create_model(
    "PhantomParams",
    __config__=ConfigDict(extra="forbid", strict=True, title="PhantomParams"),
    **_numeric_fields(PhantomParams, PHANTOM_BOUNDS, {"target_depth_mm": "null: the geometry's default depth"}),
)
"""``PhantomParams`` as a request/response model: same fields, defaults and ranges."""

_ESTIMATE_BOUNDS = {
    **{f: (1e-3, 1e4) for f in ("skin_modulus_ratio", "target_modulus_ratio", "gel_modulus_kpa")},
    **{f: (1e-3, 200.0) for f in ("skin_thickness_mm", "target_depth_mm", "target_diameter_mm")},
    "offset_mm": (-50.0, 50.0),
    **{f: (0.0, 1e4) for f in ("skin_modulus_ratio_sd", "target_modulus_ratio_sd", "skin_thickness_sd_mm",
                               "target_depth_sd_mm", "target_diameter_sd_mm", "offset_sd_mm")},
    "friction": (0.0, BONDED_AS), "friction_sd": (0.0, 1.0), "support_edge_sd_mm": (0.0, 20.0),
    **{f: PHANTOM_BOUNDS[f] for f in ("support_removed_fraction", "poisson_ratio", "indentor_diameter_mm")},
}
PhantomEstimateModel = create_model(
    "PhantomEstimate",
    __config__=ConfigDict(extra="forbid", strict=True, title="PhantomEstimate"),
    **_numeric_fields(PhantomEstimate, _ESTIMATE_BOUNDS, {}),
)
"""``PhantomEstimate`` (elastography output, with standard deviations) as a request model."""


class PredictRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    params: PhantomParamsModel = Field(default_factory=PhantomParamsModel)  # type: ignore[valid-type]
    indentation_mm: float = Field(DEFAULT_INDENTATION_MM, gt=0.0, le=20.0, allow_inf_nan=False)
    friction: float = Field(0.1, ge=0.0, le=BONDED_AS, allow_inf_nan=False,
                            description="Coulomb coefficient between indentor and skin (1.2: bonded; default the paper's 0.1)")


class PushRow(BaseModel):
    """One reading of a test push (the measurement schema's columns; see ``planner.narrowing``)."""

    model_config = ConfigDict(extra="forbid", strict=True)
    indentation_mm: float = Field(gt=0.0, le=100.0, allow_inf_nan=False)
    entry_mm: float | None = Field(None, ge=-100.0, le=100.0, allow_inf_nan=False,
                                   description="where the indentor met the skin, from the reference line (null: the naive entry)")
    force_n: float | None = Field(None, ge=-1000.0, le=1000.0, allow_inf_nan=False)
    force_sigma_n: float | None = Field(None, gt=0.0, le=1000.0, allow_inf_nan=False)
    target_u_mm: float | None = Field(None, ge=-100.0, le=100.0, allow_inf_nan=False)
    target_v_mm: float | None = Field(None, ge=-100.0, le=100.0, allow_inf_nan=False)
    sigma_mm: float | None = Field(None, gt=0.0, le=100.0, allow_inf_nan=False)


class PlanRequest(BaseModel):
    """Plan for explicit ``params`` (fields omitted take the defaults; the friction and support priors their
    defaults unless given here) or an elastography ``estimate`` (which holds its priors), optionally narrowed by a
    test push (``measurements``)."""

    model_config = ConfigDict(extra="forbid", strict=True)
    params: PhantomParamsModel | None = None  # type: ignore[valid-type]
    estimate: PhantomEstimateModel | None = None  # type: ignore[valid-type]
    friction: float | None = Field(None, ge=0.0, le=BONDED_AS, allow_inf_nan=False, description="with params: the friction prior's mean")
    friction_sd: float | None = Field(None, ge=0.0, le=1.0, allow_inf_nan=False, description="with params: its standard deviation")
    support_edge_sd_mm: float | None = Field(None, ge=0.0, le=20.0, allow_inf_nan=False,
                                             description="with params: how well the support's edge is known (mm)")
    measurements: list[PushRow] | None = Field(None, min_length=1, max_length=200, description="a test push's readings")
    force_sigma_n: float | None = Field(None, gt=0.0, le=1000.0, allow_inf_nan=False)
    sigma_mm: float | None = Field(None, gt=0.0, le=100.0, allow_inf_nan=False)
    indentation_mm: float = Field(DEFAULT_INDENTATION_MM, gt=0.0, le=20.0, allow_inf_nan=False)
    tolerance_mm: float = Field(DEFAULT_TOLERANCE_MM, gt=0.0, le=100.0, allow_inf_nan=False)
    samples: int = Field(256, ge=MIN_SAMPLES, le=4096, description="draws of an uncertain estimate")
    seed: int = Field(0, ge=0, le=2**31 - 1)

    @model_validator(mode="after")
    def _one_input(self) -> PlanRequest:
        if self.params is not None and self.estimate is not None:
            raise ValueError("give either params or estimate, not both")
        if self.estimate is not None and any(v is not None for v in (self.friction, self.friction_sd, self.support_edge_sd_mm)):
            raise ValueError("friction, friction_sd and support_edge_sd_mm go inside the estimate when an estimate is given")
        return self

    def priors(self) -> dict[str, float]:
        return {k: v for k, v in (("friction", self.friction), ("friction_sd", self.friction_sd),
                                  ("support_edge_sd_mm", self.support_edge_sd_mm)) if v is not None}

    def push(self) -> list[dict[str, float]] | None:
        """The readings as table rows: a field left out of every row is not a column."""
        if self.measurements is None:
            return None
        rows = [r.model_dump(exclude_none=True) for r in self.measurements]
        cols = set().union(*rows)
        missing = sorted(c for c in cols if any(c not in r for r in rows))
        if missing:
            raise ValueError(f"measurements: {missing[0]} is given in some readings and not in others; give it in every one")
        return rows


def _response_model(record: type, name: str, nested: dict[type, type]) -> type[BaseModel]:
    hints = typing.get_type_hints(record)
    fields = {f.name: (nested.get(hints[f.name], hints[f.name]), ...) for f in dataclasses.fields(record)}
    return create_model(name, __config__=ConfigDict(title=name), **fields)


PlanResponse = _response_model(Plan, "Plan", {PhantomParams: PhantomParamsModel})


class PredictResponse(BaseModel):
    indentation_mm: float
    friction: float
    motion_mm: float
    motion_lo_mm: float
    motion_hi_mm: float
    displacement_mm: list[float]
    displacement_lo_mm: list[float]
    displacement_hi_mm: list[float]
    force_n: float
    force_lo_n: float
    force_hi_n: float
    level: float
    extrapolating: bool
    reasons: list[str]
    model_version: str


class SectionRequest(BaseModel):
    """The phantom to draw."""

    model_config = ConfigDict(extra="forbid", strict=True)
    params: PhantomParamsModel = Field(default_factory=PhantomParamsModel)  # type: ignore[valid-type]


class SensitivityRequest(BaseModel):
    """The phantom, depth and friction to perturb around."""

    model_config = ConfigDict(extra="forbid", strict=True)
    params: PhantomParamsModel = Field(default_factory=PhantomParamsModel)  # type: ignore[valid-type]
    indentation_mm: float = Field(DEFAULT_INDENTATION_MM, gt=0.0, le=20.0, allow_inf_nan=False)
    friction: float = Field(DEFAULT_FRICTION, ge=0.0, le=BONDED_AS, allow_inf_nan=False)
    steps: dict[Literal[tuple(_STEPS)], float] | None = Field(  # type: ignore[valid-type]
        None, description="a step per parameter (mm, or a factor above 1 for a modulus) instead of the defaults")


class ErrorMessage(BaseModel):
    detail: str


ERRORS = {
    400: {"model": ErrorMessage, "description": "a body that cannot be read (not UTF-8, truncated)"},
    401: {"model": ErrorMessage, "description": "no access token, on a server open beyond loopback (Authorization: Bearer)"},
    413: {"model": ErrorMessage, "description": f"a body over {MAX_BODY_BYTES} bytes"},
    422: {"description": "invalid input: malformed JSON, wrong types, out-of-range values, a phantom that does not fit"},
}


class Health(BaseModel):
    status: Literal["ok"]
    model_version: str


def _record_error(exc: Exception, where: str) -> JSONResponse:
    """A record's own validation error as a FastAPI-style field-level 422."""
    msg = str(exc)
    m = _FIELD_IN_MESSAGE.match(msg)
    loc = ["body", where] + ([m.group(1)] if m else [])
    return JSONResponse(status_code=422, content={"detail": [{"loc": loc, "msg": msg, "type": "value_error"}]})


def json_safe(value: Any) -> Any:
    """``value`` with what JSON cannot carry spelled out: non-finite numbers as ``"NaN"``/``"Infinity"``, strings
    with lone surrogates escaped, exceptions and other objects as their text."""
    if isinstance(value, float):
        return value if math.isfinite(value) else ("NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity"))
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    if isinstance(value, (bool, int)) or value is None:
        return value
    if isinstance(value, dict):
        return {json_safe(str(k)): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return json_safe(str(value))


class Guard:
    """ASGI middleware: any exception that escapes the app becomes a JSON 500 here, where it is logged and not
    raised further (Starlette's outermost middleware re-raises it, and uvicorn then drops the keep-alive
    connection, failing the client's next request too)."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        started = False

        async def tracked(message: dict) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracked)
        except Exception as exc:  # noqa: BLE001 - a server fault: answered, logged, the connection kept
            logger.exception("internal error on %s", scope.get("path"))
            if not started:
                await _send_json(send, 500, {"detail": f"internal error ({type(exc).__name__})"})


class RateLimit:
    """ASGI middleware: at most ``per_second`` requests a second from one client address (a token bucket of
    ``burst``), the rest answered 429 with ``Retry-After``; off when ``per_second`` is 0. A bucket that has
    filled up again is dropped (at most once a second, ``prune``): it is the same as a new client's, and a
    server open to a ward's network meets many addresses."""

    def __init__(self, app: Any, per_second: float = 0.0, burst: int = 20) -> None:
        self.app, self.rate, self.burst = app, float(per_second), max(1, int(burst))
        self._buckets: dict[str, tuple[float, float]] = {}
        self._lock = threading.Lock()
        self._pruned_at = time.monotonic()

    def prune(self, now: float) -> None:
        """Drop the buckets that are full again (call with the lock held)."""
        self._buckets = {c: (tokens, last) for c, (tokens, last) in self._buckets.items()
                         if tokens + (now - last) * self.rate < self.burst}
        self._pruned_at = now

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and self.rate > 0:
            client = (scope.get("client") or ("?", 0))[0]
            now = time.monotonic()
            with self._lock:
                if now - self._pruned_at >= 1.0:
                    self.prune(now)
                tokens, last = self._buckets.get(client, (float(self.burst), now))
                tokens = min(float(self.burst), tokens + (now - last) * self.rate)
                allowed = tokens >= 1.0
                self._buckets[client] = (tokens - 1.0 if allowed else tokens, now)
            if not allowed:
                return await _send_json(send, 429, {"detail": f"more than {self.rate:g} requests a second from {client}"},
                                        [(b"retry-after", b"1")])
        await self.app(scope, receive, send)


async def _send_json(send: Any, status: int, content: dict, headers: list | None = None) -> None:
    import json

    body = json.dumps(content).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *(headers or [])]})
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """ASGI middleware: refuse request bodies over ``limit`` bytes with 413, whether or not they say their length;
    paths in ``larger`` (an image upload) have their own limit."""

    def __init__(self, app: Any, limit: int = MAX_BODY_BYTES, larger: dict[str, int] | None = None) -> None:
        self.app, self.default, self.larger = app, limit, dict(larger or {})

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.larger.get(scope.get("path", ""), self.default)
        for key, value in scope.get("headers", []):
            if key == b"content-length" and value.isdigit() and int(value) > limit:
                return await self._refuse(send, limit)
        # Read the whole body first (at most ``limit`` bytes are kept), then replay it to the app.
        chunks, seen, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return await self.app(scope, _replay([message], receive), send)
            seen += len(message.get("body", b""))
            if seen > limit:
                return await self._refuse(send, limit)
            chunks.append(message)
            more = message.get("more_body", False)
        await self.app(scope, _replay(chunks, receive), send)

    async def _refuse(self, send: Any, limit: int) -> None:
        await _send_json(send, 413, {"detail": f"request body over {limit} bytes"})


class TokenAuth:
    """ASGI middleware: with a ``token``, every API request (``/v1/...``) must carry ``Authorization: Bearer
    <token>`` or is answered 401; the page and its assets (no data in them) load without it, so the page can
    ask for the token. Off (``token`` None) on a loopback address."""

    PUBLIC = ("/", "/docs", "/redoc", "/openapi.json", "/favicon.ico")

    def __init__(self, app: Any, token: str | None = None) -> None:
        self.app, self.token = app, token.encode() if token else None

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and self.token is not None:
            path = scope.get("path", "")
            if not (path in self.PUBLIC or path.startswith(("/station/", "/docs/", "/static-offline-docs/"))):
                import hmac

                scheme, _, given = dict(scope.get("headers", [])).get(b"authorization", b"").partition(b" ")
                if scheme.lower() != b"bearer" or not hmac.compare_digest(given.strip(), self.token):
                    return await _send_json(send, 401, {"detail": "this server requires its access token: send "
                                                                  "'Authorization: Bearer <token>' (see targetmotion serve's start message)"},
                                            [(b"www-authenticate", b"Bearer")])
        await self.app(scope, receive, send)


def _replay(messages: list[dict], receive: Any) -> Any:
    """A ``receive`` that hands out ``messages`` first, then defers to the real one (disconnects)."""
    queue = list(messages)

    async def replay() -> dict:
        return queue.pop(0) if queue else await receive()

    return replay


_WORKER_PLANNER: Planner | None = None


def _init_worker(ref: str) -> None:
    """A plan worker: niced (the server's own process answers first), one BLAS thread, its planner loaded once."""
    global _WORKER_PLANNER
    import os

    from threadpoolctl import threadpool_limits

    os.nice(10)
    threadpool_limits(1)
    _WORKER_PLANNER = Planner.load(ref)


def _plan_in_worker(estimate: dict, indentation_mm: float, tolerance_mm: float, samples: int, seed: int,
                    extra: dict | None = None) -> dict:
    assert _WORKER_PLANNER is not None
    return _WORKER_PLANNER.plan(PhantomEstimate.from_dict(estimate), indentation_mm, tolerance_mm=tolerance_mm,
                                samples=samples, seed=seed, **(extra or {})).to_dict()


class PlanPool:
    """Worker processes for large sampled plans, started on first use (``spawn``: no state forked from the
    server's threads)."""

    def __init__(self, ref: str, workers: int) -> None:
        self.ref, self.workers, self._pool = ref, workers, None

    async def run(self, *args: Any) -> dict:
        """``_plan_in_worker(*args)`` in a worker; a pool broken by a worker's death is replaced once."""
        import asyncio
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        for attempt in range(2):
            pool = self._pool
            if pool is None:
                pool = self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                                        initializer=_init_worker, initargs=(self.ref,))
            try:
                return await asyncio.get_running_loop().run_in_executor(pool, _plan_in_worker, *args)
            except BrokenProcessPool:
                if self._pool is pool:  # the first request to see it replaces it; later ones just retry
                    logger.warning("a plan worker died; starting a new pool")
                    pool.shutdown(wait=False, cancel_futures=True)
                    self._pool = None
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


def _station_routes(app: FastAPI, planner: Planner) -> None:
    """The page, its assets and the routes only it needs (``/v1/space``, ``/v1/section``, ``/v1/sensitivity``,
    ``/v1/estimate``) on ``app``."""
    from starlette.concurrency import run_in_threadpool

    from fem.paths import package_data
    from planner.station import ASSETS, MAX_UPLOAD_BYTES, SENSITIVITY_STEPS, sensitivity, space

    def params_of(body: Any) -> PhantomParams:
        return PhantomParams.from_dict(body.params.model_dump())

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def page() -> Any:
        return FileResponse(package_data("planner", "station", "index.html"), media_type="text/html")

    @app.get("/station/{name}", include_in_schema=False)
    def asset(name: str) -> Any:
        if name not in ASSETS:
            return JSONResponse(status_code=404, content={"detail": f"no station asset {name!r}"})
        kind = {"html": "text/html", "js": "text/javascript", "css": "text/css"}[name.rsplit(".", 1)[1]]
        return FileResponse(package_data("planner", "station", name), media_type=kind)

    @app.get("/v1/space")
    def get_space() -> dict:
        """The planning form's fields: labels, units, defaults, allowed and trained ranges."""
        return space(planner)

    @app.post("/v1/section", responses=ERRORS)
    def post_section(body: SectionRequest) -> Any:
        """The phantom's section through the needle axis in the image frame (lateral, depth; mm), for drawing."""
        from planner.section import section

        try:
            return section(params_of(body))
        except (ValueError, TypeError) as exc:
            return _record_error(exc, "params")

    @app.post("/v1/sensitivity", responses=ERRORS)
    def post_sensitivity(body: SensitivityRequest) -> Any:
        """How much the predicted target motion changes as each parameter moves by its step either way."""
        steps = body.steps or {}
        for name, step in steps.items():
            kind = SENSITIVITY_STEPS[name][0]
            if not (math.isfinite(step) and (step > 1.0 if kind == "factor" else step > 0.0)):
                return _record_error(ValueError(f"steps.{name}: got {step!r}; allowed: "
                                                f"{'a factor > 1' if kind == 'factor' else 'a step > 0'}"), "steps")
        try:
            return {"indentation_mm": body.indentation_mm, "friction": body.friction, "model_version": planner.version,
                    "parameters": sensitivity(planner, params_of(body), body.indentation_mm, body.friction, steps)}
        except (ValueError, TypeError) as exc:
            return _record_error(exc, "params")

    @app.post("/v1/estimate", responses={**ERRORS, 413: {"description": f"an image over {MAX_UPLOAD_BYTES} bytes"}},
              openapi_extra={"requestBody": {"required": True, "content": {"application/octet-stream": {
                  "schema": {"type": "string", "format": "binary"}}}}})
    async def post_estimate(
        request: Request,
        format: Literal["npz", "npy", "csv", "dcm"] = Query(..., description="the image's file format"),
        pixel_spacing_mm: str | None = Query(None, pattern=r"^[0-9.eE+-]+,[0-9.eE+-]+$",
                                             description="AXIAL,LATERAL in mm, where the file does not carry it"),
        geometry: Literal[GEOMETRIES] = Query("cube"),  # type: ignore[valid-type]
        support: Literal[SUPPORTS] = Query("full"),  # type: ignore[valid-type]
        gel_modulus_kpa: float = Query(10.0, gt=0.0, le=1e4, allow_inf_nan=False),
        indentor_x_mm: float = Query(0.0, ge=-100.0, le=100.0, allow_inf_nan=False,
                                     description="the needle line's lateral position in the image (0: its middle)"),
    ) -> Any:
        """A strain image (the request body, in memory only) -> modulus map -> ``PhantomEstimate`` (the body of a
        ``POST /v1/plan`` as ``estimate``), with the fit's values, standard deviations and residual."""
        from elastography.images import ImageError, Upload, read_strain_image
        from elastography.inverse import InverseConfig
        from elastography.pipeline import CompressionSetup, run_elastography

        data = await request.body()
        if not data:
            return JSONResponse(status_code=422, content={"detail": [{"loc": ["body"], "msg": "empty body: send the image's bytes",
                                                                       "type": "value_error"}]})

        def run() -> dict:
            try:
                spacing = [float(v) for v in pixel_spacing_mm.split(",")] if pixel_spacing_mm else None
            except ValueError:
                raise ImageError(f"pixel_spacing_mm: got {pixel_spacing_mm!r}; expected two numbers AXIAL,LATERAL in mm "
                                 "(e.g. 0.2,0.2)") from None
            image = read_strain_image(Upload(data, format), pixel_spacing_mm=spacing)
            setup = CompressionSetup(gel_modulus_kpa=gel_modulus_kpa, indentor_x_mm=indentor_x_mm, geometry=geometry,
                                     support=support)
            result = run_elastography(image, setup, InverseConfig(poisson_ratio=setup.poisson_ratio))
            doc = result.to_dict()
            return {k: doc[k] for k in ("estimate", "segmentation", "image")} | {
                "reconstruction": {k: doc["reconstruction"][k] for k in ("iterations", "converged", "seconds")}}

        try:
            return await run_in_threadpool(run)
        except (ImageError, ValueError) as exc:  # ReconstructionError is a ValueError
            return JSONResponse(status_code=422, content={"detail": [{"loc": ["body"], "msg": str(exc), "type": "value_error"}]})


def create_app(model: str | Planner = "champion", rate_limit: float = 0.0, plan_workers: int = 2,
               token: str | None = None) -> FastAPI:
    """The app with its planner loaded (a model reference, or a ``Planner``); ``rate_limit`` requests a second
    per client (0: no limit); ``plan_workers`` processes for large plans (0, or a ``Planner``: threads only);
    ``token``: the access token every API request must carry (``TokenAuth``; None: none asked)."""
    import contextlib

    from starlette.concurrency import run_in_threadpool

    planner = model if isinstance(model, Planner) else Planner.load(model)
    # Workers load the model themselves: only a fixed reference (the shipped champion, a directory) guarantees it is
    # the server's; the registry's alias may move meanwhile, so its plans stay in threads.
    pool = PlanPool(model, plan_workers) if isinstance(model, str) and model != "registry" and plan_workers > 0 else None

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> Any:
        yield
        if pool is not None:
            pool.close()

    app = FastAPIOffline(title="targetmotion planner", version=API_VERSION, lifespan=lifespan,
                         description="Target-motion prediction and insertion offsets for needle-based interventions.")
    app.state.planner = planner

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": json_safe(exc.errors())})

    @app.get("/v1/health", response_model=Health)
    async def health() -> dict:  # no work to do: answered on the event loop, never behind a worker thread
        return {"status": "ok", "model_version": planner.version}

    @app.get("/v1/model")
    def model_info() -> dict:
        """The model that answers: version, training data, features and metrics."""
        return jsonable_encoder(planner.info())

    @app.post("/v1/predict", response_model=PredictResponse, responses=ERRORS)
    def predict(body: PredictRequest) -> Any:
        try:
            params = PhantomParams.from_dict(body.params.model_dump())
            return planner.predict(params, body.indentation_mm, friction=body.friction)
        except (ValueError, TypeError) as exc:
            return _record_error(exc, "params")

    @app.post("/v1/plan", response_model=PlanResponse, responses=ERRORS)
    async def plan(body: PlanRequest) -> Any:
        try:
            if body.estimate is not None:
                target: Any = PhantomEstimate.from_dict(body.estimate.model_dump())
            else:
                target = PhantomEstimate.from_params(PhantomParams.from_dict(body.params.model_dump() if body.params is not None else {}),
                                                     **body.priors())
        except (ValueError, TypeError) as exc:
            return _record_error(exc, "estimate" if body.estimate is not None else "params")
        try:
            push = body.push()
        except ValueError as exc:
            return _record_error(exc, "measurements")
        extra = {"measurements": push, "force_sigma_n": body.force_sigma_n, "sigma_mm": body.sigma_mm}
        args = (body.indentation_mm, body.tolerance_mm, body.samples, body.seed, extra)
        try:
            if pool is not None and target.uncertain and (body.samples >= LARGE_PLAN_DRAWS or push is not None):
                return JSONResponse(await pool.run(target.to_dict(), *args), headers={"x-plan-runner": "process"})
            result = await run_in_threadpool(planner.plan, target, body.indentation_mm, tolerance_mm=body.tolerance_mm,
                                             samples=body.samples, seed=body.seed, **extra)
        except ValueError as exc:  # a record's own check (an entry the plan must choose, a test push's reading, ...)
            return _record_error(exc, "measurements" if push is not None and "measurements" in str(exc) else
                                 "estimate" if body.estimate is not None else "params")
        return result.to_dict()

    from planner.station import MAX_UPLOAD_BYTES

    _station_routes(app, planner)
    app.add_middleware(BodyLimit, larger={"/v1/estimate": MAX_UPLOAD_BYTES})
    app.add_middleware(TokenAuth, token=token)
    app.add_middleware(RateLimit, per_second=rate_limit)
    app.add_middleware(Guard)
    return app
