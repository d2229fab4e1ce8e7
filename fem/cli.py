"""The FE core's commands: ``targetmotion simulate`` (one run) and ``targetmotion demo`` (the paper's cases).

``register`` adds them to the ``targetmotion`` dispatcher (``planner.cli``). ``build_inputs`` turns parsed
arguments into the run's records with the precedence defaults < ``--params``/``--config`` files <
single-field flags, without touching the FE model, so it is testable on its own. Results go to stdout
(a table, or one JSON object with ``--json``); progress and log messages go to stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import logging
import math
import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any


from fem.cases import CASE_LABELS, paper_cases
from fem.effects import describe_effects
from fem.errors import FEError
from fem.io import atomic_write_text, dumps_json, read_json
from fem.paths import home_path
from fem.params import DEFAULT_TARGET_DEPTH_MM, GEOMETRIES, SCHEMA_VERSION, SOLVERS, SUPPORTS, ModelConfig, PhantomParams
from fem.result import FEResult

logger = logging.getLogger(__name__)

_PARAM = "params."
_CONFIG = "config."
"""Prefixes of the argparse destinations of single-field flags (kept apart from the command's own options)."""

CHOICES: dict[str, tuple[str, ...]] = {"geometry": GEOMETRIES, "support": SUPPORTS, "solver": SOLVERS}
DEMO_DEPTHS_MM = (2.0, 4.0, 6.0)
"""The indentation depths the paper measured at."""


# --- flags derived from the records -------------------------------------------------------------------


def _scalar_type(f: dataclasses.Field) -> type | None:
    """``float``/``int``/``str`` for a scalar field (from its default, else its annotation), else ``None``."""
    if f.default is not dataclasses.MISSING and f.default is not None:
        kind = type(f.default)
        return kind if kind in (float, int, str) else None
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return None
    names = {t.strip() for t in str(f.type).split("|")} - {"None"}
    for name, kind in (("float", float), ("int", int), ("str", str)):
        if name in names:
            return kind
    return None


def _number_parser(record: str, field: str, kind: type) -> Any:
    expected = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            return kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{record}.{field}: got {text!r}; expected {expected}") from None

    parse.__name__ = kind.__name__
    return parse


def parse_friction(text: str) -> float | str:
    """``--friction``: a Coulomb coefficient, or ``bonded`` for the no-slip limit."""
    if text.strip().lower() == "bonded":
        return "bonded"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"ModelConfig.friction: got {text!r}; expected a Coulomb coefficient (number) or 'bonded'"
        ) from None


def parse_effect(text: str) -> dict[str, Any]:
    """``NAME[:k=v,...]`` to an ``EffectSpec`` mapping ``{"name": NAME, "params": {k: v}}``: numbers as
    floats (``inf`` too), anything else as a string (a choice, e.g. ``law=bonded``); the effect checks them."""
    name, _, rest = text.partition(":")
    name = name.strip()
    if not name:
        raise ValueError(f"--effect: got {text!r}; expected NAME or NAME:key=value,...")
    params: dict[str, float | str] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = (s.strip() for s in item.partition("="))
        if not key or not eq:
            raise ValueError(f"--effect {name}: got {item!r}; expected key=value")
        if key in params:
            raise ValueError(f"--effect {name}: parameter {key!r} given twice")
        if not value:
            raise ValueError(f"--effect {name}: parameter {key}: no value; expected key=value")
        try:
            params[key] = float(value)
        except ValueError:
            params[key] = value
    return {"name": name, "params": params}


def _effect_arg(text: str) -> dict[str, Any]:
    try:
        return parse_effect(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def record_flags(
    group: argparse._ArgumentGroup, record: type, prefix: str, skip: Sequence[str] = ()
) -> None:
    """One ``--field-name`` flag per scalar field of ``record``, typed from the field's default."""
    rname = record.__name__
    for f in dataclasses.fields(record):
        friction = record is ModelConfig and f.name == "friction"
        kind = _scalar_type(f)
        if f.name in skip or (kind is None and not friction):
            continue
        flag = "--" + f.name.replace("_", "-")
        if f.name == "target_depth_mm" and record is PhantomParams:
            default = "per geometry: " + ", ".join(f"{g} {d:g}" for g, d in DEFAULT_TARGET_DEPTH_MM.items())
        else:
            default = "set from the other fields" if f.default is None else repr(f.default)
        kwargs: dict[str, Any] = dict(dest=prefix + f.name, default=None, help=f"{rname}.{f.name} (default: {default})")
        if friction:
            kwargs.update(type=parse_friction, metavar="MU|bonded")
        elif f.name in CHOICES:
            kwargs.update(choices=CHOICES[f.name])
        elif kind in (int, float):
            kwargs.update(type=_number_parser(rname, f.name, kind), metavar="INT" if kind is int else "X")
        else:
            kwargs.update(metavar="TEXT")
        group.add_argument(flag, **kwargs)


# --- inputs: defaults < files < flags -------------------------------------------------------------------


def load_record_file(path: str | os.PathLike[str] | None, member: str, flag: str) -> dict[str, Any]:
    """The JSON object in ``path``; a result or ``--json`` summary is accepted too (its ``member`` is used)."""
    if path is None:
        return {}
    try:
        doc = read_json(path)
    except OSError as exc:
        raise ValueError(f"{flag}: cannot read {path}: {exc.strerror or exc}") from None
    if not isinstance(doc, Mapping):
        raise TypeError(f"{flag} {path}: expected a JSON object, got {type(doc).__name__}")
    if isinstance(doc.get(member), Mapping):
        doc = doc[member]
    return dict(doc)


def merge_inputs(
    params_doc: Mapping[str, Any],
    config_doc: Mapping[str, Any],
    param_flags: Mapping[str, Any],
    config_flags: Mapping[str, Any],
) -> tuple[PhantomParams, ModelConfig]:
    """Build and validate the records: each flag replaces the same field from the file, files the defaults.

    A repeated ``--effect`` replaces the config file's ``effects`` list as a whole.
    """
    params = PhantomParams.from_dict({**params_doc, **param_flags})
    config = ModelConfig.from_dict({**config_doc, **config_flags})
    return params, config


def build_inputs(args: argparse.Namespace) -> tuple[PhantomParams, ModelConfig]:
    """``(params, config)`` from the parsed ``simulate`` arguments (see ``merge_inputs``)."""
    given = vars(args)
    param_flags = {k[len(_PARAM) :]: v for k, v in given.items() if k.startswith(_PARAM) and v is not None}
    config_flags = {k[len(_CONFIG) :]: v for k, v in given.items() if k.startswith(_CONFIG) and v is not None}
    if given.get("effect"):
        config_flags["effects"] = list(given["effect"])
    return merge_inputs(
        load_record_file(given.get("params_file"), "params", "--params"),
        load_record_file(given.get("config_file"), "config", "--config"),
        param_flags,
        config_flags,
    )


# --- output ---------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Send everything written to stdout, by Python or by C libraries (gmsh), to stderr meanwhile.

    stdout carries only the command's result (a table or one JSON object), so library chatter during a solve
    must not land there.
    """
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable fd 1 (embedded interpreter): redirect Python-level writes only
        with contextlib.redirect_stdout(sys.stderr):
            yield
        return
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        with contextlib.suppress(Exception):
            ctypes.CDLL(None).fflush(None)  # C stdio buffers still bound for fd 1
        os.dup2(saved, 1)
        os.close(saved)


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Plain-text table: first column left-aligned (names), the others right-aligned (numbers)."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def _num(x: float, spec: str) -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x + 0.0, spec)


def _describe(params: PhantomParams, config: ModelConfig) -> str:
    support = "full" if params.support == "full" else f"partial ({params.support_removed_fraction:g} of the face freed)"
    friction = config.contact_law if config.contact_law != "coulomb" else f"coulomb {config.friction:g}"
    effects = ", ".join(e.name for e in config.effects) or "none"
    return (
        f"{params.geometry}, {support} support; contact {friction}; P{config.element_order} tetrahedra, "
        f"mesh refinement {config.mesh_refinement:g}; {config.indentation_mm:g} mm in {config.load_steps} load steps; "
        f"effects: {effects}"
    )


def _materials(p: PhantomParams) -> str:
    return (
        f"skin {p.skin_thickness_mm:g} mm, {p.skin_modulus_mpa:g} MPa; gel {p.gel_modulus_kpa:g} kPa; "
        f"target {p.target_diameter_mm:g} mm, {p.target_modulus_mpa:g} MPa, {p.target_depth_mm:g} mm deep, "
        f"offset {p.offset_mm:g} mm; indentor {p.indentor_diameter_mm:g} mm; Poisson ratio {p.poisson_ratio:g}"
    )


def _cost(result: FEResult) -> str:
    """Size and wall time, with the top-level parts; a part's own parts (``newton_<part>``) in brackets after it."""
    timings = result.timings_s

    def part(k: str) -> str:
        sub = ", ".join(f"{s.removeprefix(k + '_')} {v:.2f}" for s, v in timings.items() if s.startswith(k + "_"))
        return f"{k} {timings[k]:.2f} s" + (f" [{sub}]" if sub else "")

    parts = ", ".join(part(k) for k in timings if k != "total" and not any(k.startswith(t + "_") for t in timings))
    wall = f"wall {result.wall_s:.2f} s" if math.isfinite(result.wall_s) else "wall n/a"
    return f"DOFs {result.dofs:,}  elements {result.elements:,}  {wall}" + (f" ({parts})" if parts else "")


def format_steps(result: FEResult) -> str:
    """The human summary of one run: a row per load step (with the penetration past a rupture), the effects'
    scalar outputs (e.g. where the skin ruptured) and a footer with its size and cost."""
    headers = ["step", "indentation mm", "force N", "target motion mm", "u mm", "v mm", "w mm", "contact nodes"]
    cut = any(s.penetration_mm > 0 for s in result.steps)  # past a rupture: how far the indentor has cut in
    rows = [
        [
            str(i),
            _num(s.indentation_mm, ".3f"),
            _num(s.force_n, ".4g"),
            _num(s.target_motion_mm, ".4f"),
            *(_num(c, ".4f") for c in s.target_displacement_mm),
            str(s.contact_nodes),
            *([_num(s.penetration_mm, ".3f")] if cut else []),
        ]
        for i, s in enumerate(result.steps, 1)
    ]
    lines = [_describe(result.params, result.config), _materials(result.params), ""]
    if result.steps:
        lines += [_table(headers + ["penetration mm"] * cut, rows), ""]
    scalars = {k: v for k, v in result.effect_outputs.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    if scalars:
        lines.append("effect outputs: " + ", ".join(f"{k} {v:.6g}" for k, v in scalars.items()))
    lines.append(_cost(result))
    if result.status != "ok":
        lines.append(f"status: {result.status}: {result.failure_reason}")
    return "\n".join(lines)


def value_at(result: FEResult, indentation_mm: float, quantity: str = "target_motion_mm") -> float:
    """``result.value_at`` (kept for the CLI's callers)."""
    return result.value_at(indentation_mm, quantity)


# --- commands -------------------------------------------------------------------------------------------


def _simulate(args: argparse.Namespace) -> int:
    if args.vtk and (Path(args.vtk).is_dir() or Path(args.vtk).suffix.lower() != ".vtu"):
        raise ValueError(f"--vtk {args.vtk}: give the path of a .vtu file to write (VTK unstructured grid, for ParaView)")
    params, config = build_inputs(args)
    plot_section = None
    if args.figure is not None:
        from fem.figures import plot_section  # the section figure (paper Fig. 5B); needed only with --figure
    from fem.model import solve

    logger.info("simulate: %s", _describe(params, config))
    with _stdout_to_stderr():
        sol = solve(params, config)
    result: FEResult = sol.result
    if args.vtk and result.status == "ok":
        from fem.export import write_vtu  # meshio loads only for --vtk

        logger.info("simulate: wrote %s (ParaView)", write_vtu(sol, args.vtk))
    if plot_section is not None and result.status == "ok":
        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        with _stdout_to_stderr():
            plot_section(sol, args.figure)
        logger.info("simulate: wrote %s", args.figure)
    if args.json:
        print(dumps_json(result.summary()))
    else:
        print(format_steps(result))
    if result.status != "ok":
        raise FEError(f"the FE run failed: {result.failure_reason}")
    return 0


def demo_row(name: str, result: FEResult | None, failure: str = "") -> dict[str, Any]:
    """One case of the demo table: target motion at the paper's depths, force at the deepest, size, cost."""
    ok = result is not None and result.status == "ok"
    row: dict[str, Any] = {"case": name, "status": "ok" if ok else "failed"}
    row["failure_reason"] = "" if ok else (failure or (result.failure_reason if result else ""))
    for d in DEMO_DEPTHS_MM:
        row[f"target_motion_mm_at_{d:g}mm"] = value_at(result, d) if ok else math.nan
    row[f"force_n_at_{DEMO_DEPTHS_MM[-1]:g}mm"] = value_at(result, DEMO_DEPTHS_MM[-1], "force_n") if ok else math.nan
    row["dofs"] = result.dofs if result else 0
    row["wall_s"] = result.wall_s if result else math.nan
    return row


def format_demo(rows: Sequence[Mapping[str, Any]], labels: Mapping[str, str]) -> str:
    depths = ", ".join(f"{d:g}" for d in DEMO_DEPTHS_MM)
    headers = ["case", *(f"motion@{d:g}mm mm" for d in DEMO_DEPTHS_MM), f"force@{DEMO_DEPTHS_MM[-1]:g}mm N", "DOFs", "wall s"]
    body = []
    for r in rows:
        if r["status"] != "ok":
            body.append([labels.get(r["case"], r["case"]), "failed", "", "", "", "", ""])
            continue
        body.append(
            [
                labels.get(r["case"], r["case"]),
                *(_num(r[f"target_motion_mm_at_{d:g}mm"], ".4f") for d in DEMO_DEPTHS_MM),
                _num(r[f"force_n_at_{DEMO_DEPTHS_MM[-1]:g}mm"], ".4g"),
                f"{r['dofs']:,}",
                _num(r["wall_s"], ".1f"),
            ]
        )
    notes = [f"{labels.get(r['case'], r['case'])} failed: {r['failure_reason']}" for r in rows if r["status"] != "ok"]
    title = f"Target motion (in-plane, mm) of the paper's cases at {depths} mm indentation"
    return "\n".join([title, "", _table(headers, body), *([""] + notes if notes else [])])


def _demo(args: argparse.Namespace) -> int:
    config = ModelConfig() if args.mesh_refinement is None else ModelConfig(mesh_refinement=args.mesh_refinement)
    cases = paper_cases()
    from fem.figures import plot_motion_curves
    from fem.model import solve

    out = Path(args.out) if args.out else home_path("demo", "fe")
    results: dict[str, FEResult] = {}
    rows = []
    for i, (name, params) in enumerate(cases.items(), 1):
        logger.info("demo [%d/%d] %s ...", i, len(cases), CASE_LABELS.get(name, name))
        failure = ""
        result = None
        try:
            with _stdout_to_stderr():
                sol = solve(params, config, keep_field=args.vtk)
            result = sol.result
            if args.vtk and result.status == "ok":
                from fem.export import write_vtu  # meshio loads only for --vtk

                logger.info("demo: wrote %s", write_vtu(sol, out / f"{name}.vtu"))
        except FEError as exc:
            failure = str(exc)
        if result is not None:
            results[name] = result
            failure = failure or result.failure_reason
        if failure:
            logger.error("demo: %s failed: %s", name, failure)
        rows.append(demo_row(name, result, failure))

    cases_json = out / "cases.json"
    doc = {
        "schema_version": SCHEMA_VERSION,
        "cases": {name: r.to_dict() for name, r in results.items()},
        "table": rows,
    }
    atomic_write_text(cases_json, dumps_json(doc, indent=1) + "\n")
    figure = None
    if any(r.steps for r in results.values()):
        figure = plot_motion_curves(results, out / "target_motion.png", labels=CASE_LABELS)
    logger.info("demo: wrote %s%s", cases_json, f" and {figure}" if figure else "")

    if args.json:
        print(dumps_json({"cases": rows, "results": str(cases_json), "figure": str(figure) if figure else None}))
    else:
        print(format_demo(rows, CASE_LABELS))
        print(f"\nresults: {cases_json}" + (f"\nfigure:  {figure}" if figure else ""))
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        reasons = "; ".join(f"{r['case']}: {r['failure_reason']}" for r in failed)
        raise FEError(f"{len(failed)} of {len(rows)} cases failed ({reasons})")
    return 0


# --- registration ---------------------------------------------------------------------------------------


def _effects(args: argparse.Namespace) -> int:
    effects = describe_effects()
    if args.json:
        print(dumps_json({"effects": effects}))
        return 0
    for e in effects:
        print(f"{e['name']}: {e['description']}")
        for p in e["parameters"]:
            allowed = "|".join(p["choices"]) if "choices" in p else f"[{p['bounds'][0]}, {p['bounds'][1]}] {p['unit']}".rstrip()
            print(f"    {p['name']:<18} {allowed:<34} default {p['default']}, baseline {p['baseline']}: {p['description']}")
        if not e["parameters"]:
            print("    (no parameters: on or off)")
        print(f"    revealed by: {', '.join(e['revealed_by'])}")
        for other, why in e["incompatible_with"].items():
            print(f"    not with {other}: {why}")
        grid = e["diagnosis"]
        print(f"    cost: {e['cost']}; diagnose: " + ("not a candidate" if grid is None else "on or off" if grid["parameter"] is None
              else f"{grid['parameter']} over {', '.join(map(str, grid['values']))}"))
        if e["source"] != "built-in":
            print(f"    plug-in: {e['source']} {e['version']}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``simulate``, ``effects`` and ``fe-demo`` to the ``targetmotion`` dispatcher."""
    eff = subparsers.add_parser(
        "effects",
        help="the library of optional physical effects, with their parameters",
        description="List every physical effect that --effect NAME:key=value,... can switch on: its parameters "
        "with units, bounds, default and baseline value (at which it reduces to the baseline model), and which "
        "measurements reveal it.",
        allow_abbrev=False,
    )
    eff.add_argument("--json", action="store_true", help="print one JSON object")
    eff.set_defaults(func=_effects)
    sim = subparsers.add_parser(
        "simulate",
        help="one FE run of an indentation",
        description="Run the FE model once. Values come from the defaults (the paper's baseline), then the "
        "--params/--config files, then the single-field flags, each overriding the one before.",
        allow_abbrev=False,
    )
    files = sim.add_argument_group("inputs")
    files.add_argument("--params", dest="params_file", metavar="P.json", help="PhantomParams as JSON (or a result/--json output)")
    files.add_argument("--config", dest="config_file", metavar="C.json", help="ModelConfig as JSON (or a result/--json output)")
    record_flags(sim.add_argument_group("phantom (PhantomParams fields)"), PhantomParams, _PARAM)
    model = sim.add_argument_group("model (ModelConfig fields)")
    record_flags(model, ModelConfig, _CONFIG, skip=("effects",))
    model.add_argument(
        "--effect",
        action="append",
        type=_effect_arg,
        metavar="NAME[:k=v,...]",
        help="switch on a physical effect (repeatable; replaces the config file's effects)",
    )
    output = sim.add_argument_group("output")
    output.add_argument("--json", action="store_true", help="print one JSON object (the result summary) instead of a table")
    output.add_argument("--figure", metavar="PATH", help="save the deformed section through the target: displacement "
                        "magnitude, and the target's displacement arrow")
    output.add_argument("--vtk", metavar="OUT.vtu", help="write the mesh with displacement, stress and materials for ParaView")
    sim.set_defaults(func=_simulate)

    demo = subparsers.add_parser(
        "fe-demo",
        help="the paper's three cases by full FE: table, figure and JSON",
        description="Run the paper's cases 1-3 (cube full support, cube partial support, hemisphere) with "
        "the default model; print a table and write target_motion.png and cases.json.",
        allow_abbrev=False,
    )
    demo.add_argument("--out", metavar="DIR", help="output directory (default demo/fe in the state home)")
    demo.add_argument(
        "--mesh-refinement",
        type=_number_parser("ModelConfig", "mesh_refinement", float),
        metavar="X",
        help="ModelConfig.mesh_refinement for every case (default: the model's default)",
    )
    demo.add_argument("--vtk", action="store_true", help="also write each case's field as CASE.vtu in the output directory (ParaView)")
    demo.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    demo.set_defaults(func=_demo)
