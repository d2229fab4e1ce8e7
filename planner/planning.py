"""Planning a needle insertion: where the target goes, and how to aim so that the needle still hits it.

Frame and terms. The needle is inserted along the phantom's indentor axis (the FE model's ``axis``: ``-z``
for the cube, ``-x`` for the hemisphere) from the entry point where that axis meets the skin; the image
plane holds the axis and the lateral direction (``lateral``) along which ``PhantomParams.offset_mm`` places
the target. Before it punctures, the needle indents the skin by ``indentation_mm`` and the target moves by
``(u, v)`` (lateral, axial into the tissue; out of plane zero by the phantoms' mirror symmetry).

- The miss of an aim is the distance from where the needle tip ends to where the target ends, in the image
  plane (the target's rest position is where the planner was told it is, so a misaligned phantom is not a
  miss in itself).
- Naive aiming: enter on the skin straight above the target's rest position (lateral position ``o``, the
  phantom's ``offset_mm``) and advance to its planned depth ``d``. The tip ends at ``(o, d)``, the target at
  ``(o + u(0), d + v(0))``: the naive miss is ``hypot(u(0), v(0))``, the motion at the naive entry.
- The plan enters at lateral position ``e`` instead (``entry_shift_mm = e - o`` from the naive entry), which
  changes the needle/target misalignment to ``o' = o - e`` and so the motion itself, and advances the needle
  by ``d + v(o')``. ``e`` solves ``o' + u(o') = 0`` (the displaced target on the needle path), found over the
  surrogate by one batched evaluation on a grid of entries and linear interpolation of the root, then
  checked by a second call.
  The shift stays inside the offsets the surrogate was trained on for the case; a root outside them leaves
  a residual lateral miss.
- The surrogate was trained with the indentor on the reference line, so an entry at ``e`` is modelled as the
  target shifted by ``-e``. The FE model with the indentor itself moved (``PhantomParams.entry_mm``) shows
  what that costs (``scripts/entry_approximation.py``): per mm of ``e`` up to 0.29 mm laterally and 0.20 mm
  in depth with partial support, 0.023 and 0.007 mm with full support, 0.003 and 0.029 mm in the hemisphere.
  Until the surrogate learns the entry position, that error (``planner/entry_error.json``, scaled with the
  indentation) is added to the bound (``Plan.approximation_mm``).

Uncertainty. With explicit parameters the surrogate's calibrated intervals (``level``, 90 % by default)
bound the residual miss. With a ``PhantomEstimate`` (elastography), ``samples`` draws of the parameters go
through the surrogate together with draws of its own error (normal, scaled to its interval); the shift
minimises the mean lateral miss over the draws and the depth the mean axial one.

Refusal. A plan whose inputs lie outside the trained space, or whose residual-miss bound exceeds
``tolerance_mm``, comes back with ``status="refused"`` and the reasons; its numbers are still filled in
for information, but an aiming system must not use them.
"""

from __future__ import annotations

import dataclasses
import math
import time
from statistics import NormalDist
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fem.geometry import phantom_geometry
from fem.params import PhantomParams, Record, phantom_columns
from fem.validation import check_choice, check_known_fields, check_number, check_schema
from planner.estimate import (FRICTION_LABEL, PRIOR_FRICTION, PRIOR_FRICTION_SD, PRIOR_SUPPORT_EDGE_SD_MM, PhantomEstimate,
                               support_edge_label)
from planner.narrowing import ESS_FLOOR, WHAT_NARROWS, narrow, push_loglik, read_push
from surrogate.features import BONDED_AS, DEFAULT_FRICTION

if TYPE_CHECKING:
    from surrogate.model import Surrogate

SCHEMA_VERSION = 3
VECTORS = ("displacement_mm", "naive_displacement_mm", "entry_point_mm", "naive_entry_point_mm", "needle_direction",
           "lateral_axis")
STATUSES = ("ok", "refused")
DEFAULT_INDENTATION_MM = 6.0
DEFAULT_TOLERANCE_MM = 1.0
GRID = 161
"""Shifts evaluated in the first batched call."""
GRID_SAMPLED, ROOT_DRAWS = 9, 64
"""With sampled inputs: entries of the first call, and the draws it uses (spread over all of them: narrowed
draws come sorted); every draw goes into the second call."""
MIN_SAMPLES, MAX_SAMPLES = 16, 65536
"""Fewest and most draws of an uncertain input that any caller (Python, CLI, HTTP) may ask for."""
TAIL_DRAWS = 10
"""A bound at level ``L`` from ``n`` draws needs at least this many draws beyond it, ``n (1 - L) >= TAIL_DRAWS``
(256 draws at 90 %: 25.6); fewer and the plan is refused, since its bound would rest on a handful of draws."""
EXTRAPOLATING_FRACTION = 0.05
"""With sampled inputs, the plan extrapolates if more than this fraction of the draws lie outside."""


@dataclass(frozen=True)
class Plan(Record):
    """A proposed insertion: predicted target motion, the aim that compensates it, and the residual miss.

    Lengths in mm, in the image frame (lateral, axial into the tissue, out of plane) unless they are
    phantom coordinates (``entry_point_mm``, ``needle_direction``, ``lateral_axis``).
    """

    status: str
    reasons: tuple[str, ...]
    params: PhantomParams
    indentation_mm: float
    motion_mm: float
    """Predicted in-plane target motion with the needle at the planned entry point."""
    motion_lo_mm: float
    motion_hi_mm: float
    displacement_mm: tuple[float, float, float]
    """Predicted (lateral u, axial v, out-of-plane w) target displacement with the proposed aim."""
    entry_shift_mm: float | None
    """Lateral shift of the planned entry point from the naive one (straight above the target), along
    ``lateral_axis``."""
    depth_correction_mm: float | None
    """How much further than the planned target depth to advance the needle."""
    insertion_depth_mm: float | None
    """How far to advance the needle from the entry point on the skin, along ``needle_direction``: the planned
    target depth plus the correction, less how much deeper the entry point lies than the reference line's
    (on the hemisphere's curved skin; nothing on the cube's flat face)."""
    entry_point_mm: tuple[float, float, float] | None
    """The planned entry point in the phantom's frame. The aim (this, the shift, the depth) is ``None`` in a
    refused plan: nothing an aiming system could act on."""
    needle_direction: tuple[float, float, float]
    lateral_axis: tuple[float, float, float]
    residual_miss_mm: float
    """Expected distance between the needle tip and the displaced target with the proposed aim."""
    residual_miss_hi_mm: float
    """Bound on that distance at the interval level (the surrogate's intervals, and the input draws)."""
    naive_motion_mm: float
    """Predicted in-plane target motion with the needle at the naive entry (straight above the target)."""
    naive_miss_mm: float
    """Expected miss of naive aiming (entry above the target, advanced to its planned depth)."""
    level: float
    tolerance_mm: float
    extrapolating: bool
    model_version: str
    naive_displacement_mm: tuple[float, float, float]
    """Predicted (lateral, axial, out-of-plane) target displacement with the needle at the naive entry."""
    naive_entry_point_mm: tuple[float, float, float]
    """The naive entry point (straight above the target at rest) in the phantom's frame."""
    approximation_mm: float = 0.0
    """The part of the bound that covers modelling the entry shift as a target shift (``entry_error``)."""
    input_samples: int = 0
    """Draws of the uncertain inputs (0: every input known exactly)."""
    inputs: tuple[dict[str, Any], ...] = ()
    """What the plan assumed about each uncertain input, and about the friction and the support however known:
    ``name``, ``label``, ``unit``, ``mean``, ``sd`` (narrowed where a test push narrowed it), ``stated`` (in the
    user's terms), ``source`` (prior, estimate, narrowed by a file, given) and ``bound_if_known_mm`` (the bound
    with that input known exactly at its mean: how much of the miss it drives)."""
    narrowing: dict[str, Any] | None = None
    """With a test push: its source, what it measured, the effective draws, the fit (chi-square) and per input
    the prior and narrowed mean and standard deviation (``planner.narrowing``)."""
    elapsed_ms: float = 0.0
    schema_version: int = field(default=SCHEMA_VERSION)

    def __post_init__(self) -> None:
        check_choice("Plan", "status", self.status, STATUSES)
        if not isinstance(self.params, PhantomParams):
            raise TypeError(f"Plan.params: got {type(self.params).__name__}; expected PhantomParams")
        object.__setattr__(self, "reasons", tuple(str(r) for r in self.reasons))
        object.__setattr__(self, "inputs", tuple(dict(d) for d in self.inputs))
        aim = (self.entry_shift_mm, self.depth_correction_mm, self.insertion_depth_mm, self.entry_point_mm)
        if self.ok and any(a is None for a in aim):
            raise ValueError("Plan: an ok plan needs its aim (entry_shift_mm, depth_correction_mm, insertion_depth_mm, entry_point_mm)")
        if not self.ok and any(a is not None for a in aim):
            raise ValueError("Plan: a refused plan carries no aim (entry_shift_mm ... entry_point_mm must be null)")
        for name in ("entry_shift_mm", "depth_correction_mm", "insertion_depth_mm"):
            if getattr(self, name) is not None:
                check_number("Plan", name, getattr(self, name))
        for name in VECTORS:
            if getattr(self, name) is None:
                continue
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 3:
                raise ValueError(f"Plan.{name}: got {len(v)} components; expected 3")
            object.__setattr__(self, name, v)
        for f in dataclasses.fields(self):
            if f.type == "float":
                check_number("Plan", f.name, getattr(self, f.name))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["params"] = self.params.to_dict()
        out["reasons"] = list(self.reasons)
        out["inputs"] = [dict(d) for d in self.inputs]
        for name in VECTORS:
            out[name] = None if out[name] is None else list(out[name])
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Plan:
        if not isinstance(data, Mapping):
            raise TypeError(f"Plan: expected a JSON object (mapping), got {type(data).__name__}")
        check_schema("Plan", data, SCHEMA_VERSION)
        check_known_fields("Plan", data, {f.name for f in dataclasses.fields(cls)})
        body = dict(data)
        body["params"] = PhantomParams.from_dict(body["params"])
        return cls(**body)

    def summary(self) -> str:
        """A readable account for a terminal; a refused plan gives its reasons and no aim."""
        p, level = self.params, f"{100 * self.level:.0f} %"
        nu, nv, _ = self.naive_displacement_mm
        u, v, _ = self.displacement_mm
        lines = [
            f"plan for the {p.geometry} ({p.support} support): target {p.target_diameter_mm:g} mm across, "
            f"{p.target_depth_mm:g} mm deep, {p.offset_mm:g} mm off the reference line; "
            f"the needle indents the skin {self.indentation_mm:g} mm before it punctures",
            f"  status         {self.status.upper()}" + (": no aim is given" if not self.ok else "")
            + "".join(f"\n    - {r}" for r in self.reasons),
            f"  naive aim      enter straight above the target at {_vec(self.naive_entry_point_mm)} mm: the target moves "
            f"{self.naive_motion_mm:.3f} mm (lateral {nu:+.3f}, axial {nv:+.3f}) and the needle tip misses it by "
            f"{self.naive_miss_mm:.3f} mm",
        ]
        if self.ok:
            lines += [
                f"  planned aim    enter {self.entry_shift_mm:+.3f} mm along {_vec(self.lateral_axis, 'g')} from there, at "
                f"{_vec(self.entry_point_mm)} mm, and advance {self.insertion_depth_mm:.3f} mm along "
                f"{_vec(self.needle_direction, 'g')} ({self.depth_correction_mm:+.3f} mm beyond the target's planned depth)",
                f"  target motion  {self.motion_mm:.3f} mm with the needle at the planned entry ({level} interval "
                f"{self.motion_lo_mm:.3f}-{self.motion_hi_mm:.3f}; lateral {u:+.3f}, axial {v:+.3f})",
            ]
        lines += [
            f"  residual miss  {self.residual_miss_mm:.3f} mm expected, at most {self.residual_miss_hi_mm:.3f} mm at {level} "
            f"(tolerance {self.tolerance_mm:g} mm); miss = distance from where the tip ends to where the target ends"
            + (f"\n                 the bound includes up to {self.approximation_mm:.3f} mm for the entry modelled as the "
               "target moved the other way" if self.approximation_mm >= 5e-4 else ""),
            f"  model          {self.model_version}" + (f"; {self.input_samples} input draws" if self.input_samples else "")
            + f"; {self.elapsed_ms:.2f} ms",
        ]
        if self.inputs:
            lines.append("  assumed        (bound with that input known exactly)")
            lines += [f"    {d['label']:<42} {d['stated']:<34} {d['source']}"
                      + (f"; {d['bound_if_known_mm']:.3f} mm" if d["sd"] > 0 else "") for d in self.inputs]
        if self.narrowing:
            nw = self.narrowing
            lines.append(f"  test push      {nw['source']}: {', '.join(nw['measured'])}, {nw['observations']} readings; "
                         f"{nw['effective_draws']:.0f} effective draws of {nw['pool']}; best chi-square {nw['best_chi2']:.1f}")
        return "\n".join(lines)


def _vec(v: tuple[float, ...], fmt: str = ".3f") -> str:
    return "(" + ", ".join(f"{c:{fmt}}" for c in v) + ")"


def _tile(cols: Mapping[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
    return {c: np.tile(v, k) for c, v in cols.items()}


class Planner:
    """Plans with one loaded surrogate (load it once; ``plan`` and ``predict`` take milliseconds)."""

    def __init__(self, model: Surrogate, version: str | None = None) -> None:
        self.model = model
        meta = model.meta
        self.version = version or f"surrogate {meta.get('data_hash', '?')[:12]} ({', '.join(meta.get('campaigns', []))})"

    @classmethod
    def load(cls, ref: str = "champion") -> Planner:
        from surrogate.registry import load

        model = load(ref)
        return cls(model, f"{ref}: surrogate {model.meta.get('data_hash', '?')[:12]}")

    def info(self) -> dict[str, Any]:
        m = self.model.meta
        return {"version": self.version, "data_hash": m.get("data_hash"), "campaigns": m.get("campaigns"),
                "features": m.get("features"), "cases_trained": m.get("cases_trained"), "level": m.get("level"),
                "test_metrics": m.get("test_metrics"), "history": m.get("history")}

    def knows_entry(self, case: str) -> bool:
        """Whether the model was trained with the needle's entry varied for ``case`` (``"cube_partial"``...)."""
        if "entry_mm" not in self.model.features:
            return False
        lo, hi = self.model.case_range(case, "entry_mm")
        return hi > lo

    def predict(self, params: PhantomParams, indentation_mm: float = DEFAULT_INDENTATION_MM,
                friction: float = DEFAULT_FRICTION) -> dict[str, Any]:
        """Target motion and force for one phantom at one depth and friction (the FE model's default, the paper's
        0.1, unless given), with intervals and the extrapolation flag."""
        _check_indentation(indentation_mm)
        check_number("predict", "friction", friction, low=0.0, high=BONDED_AS)
        if params.entry_mm != 0.0 and not self.knows_entry(f"{params.geometry}_{params.support}"):
            raise ValueError(f"PhantomParams.entry_mm: got {params.entry_mm:g}; this model was trained with the needle on "
                             "the reference line only (entry_mm 0): give the target's position relative to the needle "
                             "with offset_mm instead")
        cols = phantom_columns(params, 1)
        cols["indentation_mm"] = np.array([float(indentation_mm)])
        cols["friction"] = np.array([float(friction)])
        p = self.model.predict_columns(cols)
        return {
            "indentation_mm": float(indentation_mm), "friction": float(friction),
            "motion_mm": float(p.motion_mm[0]), "motion_lo_mm": float(p.motion_lo_mm[0]), "motion_hi_mm": float(p.motion_hi_mm[0]),
            "displacement_mm": [float(p.u_mm[0]), float(p.v_mm[0]), float(p.w_mm[0])],
            "displacement_lo_mm": [float(p.u_lo_mm[0]), float(p.v_lo_mm[0]), 0.0],
            "displacement_hi_mm": [float(p.u_hi_mm[0]), float(p.v_hi_mm[0]), 0.0],
            "force_n": float(p.force_n[0]), "force_lo_n": float(p.force_lo_n[0]), "force_hi_n": float(p.force_hi_n[0]),
            "level": p.level, "extrapolating": bool(p.extrapolating[0]), "reasons": p.reasons[0], "model_version": self.version,
        }

    def plan(self, target: PhantomParams | PhantomEstimate, indentation_mm: float = DEFAULT_INDENTATION_MM, *,
             tolerance_mm: float = DEFAULT_TOLERANCE_MM, samples: int = 256, seed: int = 0, measurements: Any = None,
             force_sigma_n: float | None = None, sigma_mm: float | None = None) -> Plan:
        """The aim for ``target``: explicit parameters (the phantom known, the friction and support from their
        default priors) or an estimate, its uncertain inputs sampled; ``measurements`` (a test push: a file, a
        table or a ``TestPush``) narrows them first (``planner.narrowing``)."""
        tic = time.perf_counter()
        _check_indentation(indentation_mm)
        check_number("plan", "tolerance_mm", tolerance_mm, low=0.0, low_open=True)
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or not MIN_SAMPLES <= samples <= MAX_SAMPLES:
            raise ValueError(f"plan.samples: got {samples!r}; allowed: a whole number from {MIN_SAMPLES} to {MAX_SAMPLES}")
        if isinstance(target, PhantomParams):
            est, params = PhantomEstimate.from_params(target), target
        elif isinstance(target, PhantomEstimate):
            est, params = target, target.mean_params()
        else:
            raise TypeError(f"plan: got {type(target).__name__}; expected PhantomParams or PhantomEstimate")
        case = f"{params.geometry}_{params.support}"
        level = float(self.model.meta["level"])
        why: list[str] = []
        priors, usable, held = est.priors(), [], {}
        for p in priors:  # the Table I inputs are every model's; the contact law and the support only some models'
            lo, hi = self.model.input_range(case, p.column) if p.column in ("friction", "support_removed_fraction") else (0, 1)
            if hi > lo:
                usable.append(p)
                continue
            held[p.column] = lo
            if p.name == "support_edge":
                what, how = f"the freed support fraction only at {lo:g}", f"--support-removed-fraction {lo:g} --support-edge-sd-mm 0"
            else:
                what, how = f"the {p.label} only at {lo:g}", f"--friction {lo:g} --friction-sd 0"
            why.append(f"this model knows {what} for the {params.geometry} ({params.support} support), so it cannot "
                       f"plan with it uncertain ({_stated(p, p.mean, p.sd)}): to plan with {lo:g} assumed, give {how} "
                       "(the same fields in Python and HTTP)")

        def columns_of(zs: dict[str, np.ndarray] | None, n: int) -> dict[str, np.ndarray]:
            cols = est.columns(n, params)
            for p in usable if zs is not None else ():
                cols[p.column] = p.column_of(zs[p.name])
            cols.update({c: np.full(n, v) for c, v in held.items()})
            return cols

        aware = self.knows_entry(case)
        narrowing = None
        if measurements is not None:
            push = read_push(measurements, params, force_sigma_n=force_sigma_n, sigma_mm=sigma_mm)
            if not usable:
                raise ValueError(f"measurements {push.source}: every input of this plan is known exactly (or held by the "
                                 "model), so there is nothing to narrow; give the uncertain ones their standard deviations")
            zq, outside = _z(level), []
            draws, account = narrow(
                usable, lambda zs: columns_of(zs, next(iter(zs.values())).size),
                lambda cols: push_loglik(lambda q: self.model.predict_columns(q, explain=False), cols, push, zq,
                                         lambda t, e: _aim_columns(t, e, aware), outside),
                samples, seed, push.observations)
            narrowing = {"source": push.source, "measured": push.measured, **account,
                         "outside_trained_space": outside[-1]}
            if outside[-1] > EXTRAPOLATING_FRACTION:
                depth, entry = push.depth_mm, push.entry_mm
                why.append(f"the test push's readings lie outside the surrogate's trained space for "
                           f"{100 * outside[-1]:.0f} % of the draws (depths {depth.min():g}-{depth.max():g} mm, entries "
                           f"{entry.min():+g} to {entry.max():+g} mm); the model cannot weigh them")
            if account["effective_draws"] < ESS_FLOOR:
                why.append(f"the test push narrows the inputs to {account['effective_draws']:.0f} effective draws of "
                           f"{account['pool']} (at least {ESS_FLOOR} needed for a bound that rests on enough of them)")
            if account["chi2_p_value"] < 1e-3:
                why.append(f"the test push does not fit the model at any plausible input (best chi-square "
                           f"{account['best_chi2']:.1f} for {account['observations']} readings, p = {account['chi2_p_value']:.1e}): "
                           "an effect the model lacks, wrong uncertainties, or a value in a prior's far tail (widen it); "
                           "try targetmotion diagnose on it")
        elif usable:
            rng = np.random.default_rng(seed)
            draws = columns_of({p.name: p.draw(rng, samples) for p in usable}, samples)
        else:
            draws = None
        # Which input drives the miss: the bound re-aimed with each one known at its (narrowed) mean, the rest
        # as drawn.
        known = {} if draws is None else {p.column: float(np.mean(draws[p.column])) for p in usable}
        aim = (self._aim_explicit(params, columns_of(None, 1), indentation_mm, case, aware) if draws is None
               else self._aim(params, draws, indentation_mm, case, aware, seed, known))
        bound, known_bounds = aim["bound"], dict(zip(known, aim["known_bounds"]))

        inputs, post = [], {d["name"]: d for d in (narrowing or {}).get("inputs", [])}
        for p in priors:
            without = known_bounds.get(p.column, bound)
            mean, sd = (post[p.name]["mean"], post[p.name]["sd"]) if p.name in post else (p.mean, p.sd)
            if p.column in held:  # the model's only value, in the prior's terms (an edge position, not a fraction)
                mean, sd = float(p.user_of((held[p.column] - p.offset) / p.scale)), 0.0
            source = ("held by the model" if p.column in held else f"narrowed by {narrowing['source']}" if p.name in post
                      and post[p.name]["narrowed"] else f"prior, not narrowed by {narrowing['source']}" if p.name in post
                      else _prior_source(est, p.name) if p.name in ("friction", "support_edge")
                      else f"estimate{' ' + est.source if est.source else ''}")
            inputs.append({"name": p.name, "label": p.label, "unit": p.unit, "mean": mean, "sd": sd,
                           "stated": _stated(p, mean, sd) if sd > 0 else _known(name=p.name, value=mean, unit=p.unit),
                           "source": source, "bound_if_known_mm": float(without)})
        for name, label, value, unit in (("friction", FRICTION_LABEL, est.friction, ""),
                                         ("support_edge", support_edge_label(params.geometry), None, "mm")):
            if any(d["name"] == name for d in inputs) or (name == "support_edge" and params.support != "partial"):
                continue
            value = float(held.get("friction", value)) if value is not None else est.support_edge_mm()
            inputs.append({"name": name, "label": label, "unit": unit, "mean": value, "sd": 0.0,
                           "stated": _known(name, value, unit), "source": "given", "bound_if_known_mm": float(bound)})

        if aim["extrapolating"]:
            share = "" if draws is None else f" ({100 * aim['extrap_share']:.0f} % of {samples} input draws)"
            why.append("inputs outside the surrogate's trained space" + share + ": " + "; ".join(aim["reasons"][:4]))
        if draws is not None and samples * (1 - level) < TAIL_DRAWS - 1e-9:
            need = math.ceil(TAIL_DRAWS / (1 - level) - 1e-9)
            why.append(f"{samples} input draws are too few for a {100 * level:.0f} % bound (at least {need} needed)")
        if bound > tolerance_mm:
            why.append(_over_tolerance(bound, tolerance_mm, aim, inputs, narrowing))
        s = aim["entry"]
        entry_depth = 0.0
        try:  # the entry point on the skin itself (the hemisphere's curves away from the reference line)
            at = phantom_geometry(params.replaced(entry_mm=round(s, 9)))
            entry = at.axis_origin
            entry_depth = float((at.axis_origin - at.reference_origin) @ at.axis)  # already that deep at the skin
        except ValueError as exc:
            why.append(f"the planned entry point {s:+.2f} mm from the reference line would leave the skin's usable "
                       f"area ({str(exc).split('; ', 1)[-1]})")
            entry = None
        naive_entry = params.offset_mm
        geom = phantom_geometry(params)
        tip, depth_planned = aim["tip"], params.target_depth_mm
        chosen = {} if why else {"entry_shift_mm": float(s - naive_entry), "depth_correction_mm": tip - depth_planned,
                                 "insertion_depth_mm": tip - entry_depth, "entry_point_mm": tuple(entry)}
        return Plan(
            status="refused" if why else "ok", reasons=tuple(why), params=params, indentation_mm=float(indentation_mm),
            motion_mm=aim["motion"], motion_lo_mm=aim["motion_lo"], motion_hi_mm=aim["motion_hi"], displacement_mm=aim["disp"],
            entry_shift_mm=chosen.get("entry_shift_mm"), depth_correction_mm=chosen.get("depth_correction_mm"),
            insertion_depth_mm=chosen.get("insertion_depth_mm"), entry_point_mm=chosen.get("entry_point_mm"),
            needle_direction=tuple(geom.axis), lateral_axis=tuple(geom.lateral),
            residual_miss_mm=aim["expected"], residual_miss_hi_mm=bound,
            naive_motion_mm=aim["naive_motion"], naive_miss_mm=aim["naive_miss"],
            naive_displacement_mm=aim["naive_disp"], naive_entry_point_mm=tuple(_entry_point(params, naive_entry)),
            approximation_mm=aim["approximation"], level=level, tolerance_mm=float(tolerance_mm),
            extrapolating=aim["extrapolating"], model_version=self.version,
            input_samples=0 if draws is None else samples, inputs=tuple(inputs), narrowing=narrowing,
            elapsed_ms=1e3 * (time.perf_counter() - tic),
        )

    def _aim(self, params: PhantomParams, base: dict[str, np.ndarray], indentation_mm: float, case: str,
             aware: bool, seed: int, known: Mapping[str, float] | None = None) -> dict[str, Any]:
        """The entry that puts the (mean) displaced target on the needle path, and what follows from it, for
        draws of the inputs (``base``), and the bound re-aimed with each column of ``known`` at the value given
        (``known_bounds``); one row of known inputs goes to ``_aim_explicit``."""
        n = next(iter(base.values())).size
        entries = self._entries(params, case, aware, GRID_SAMPLED)
        naive_entry = params.offset_mm  # straight above the target's (mean) rest position
        rng = np.random.default_rng(seed + 1)

        # First call: a coarse grid of entries and the naive one, on draws spread over all of them (narrowed
        # draws come sorted by their pool index, so the first ones would be a few members repeated).
        pick = np.unique(np.linspace(0, n - 1, min(n, ROOT_DRAWS)).round().astype(int))
        m = pick.size
        tried = np.append(entries, naive_entry)
        grid = _tile({c: v[pick] for c, v in base.items()}, tried.size)
        e_rows = np.repeat(tried, m)
        o_m = np.tile(base["offset_mm"][pick].astype(float), tried.size)
        grid.update(_aim_columns(o_m, e_rows, aware))
        grid["indentation_mm"] = np.full(e_rows.size, float(indentation_mm))
        g = self.model.predict_columns(grid, explain=False)
        zq, level = _z(g.level), g.level
        # The grid's curves (mean lateral miss and axial motion against the entry) without the surrogate's
        # error drawn, which would only add noise to the search; the naive block gets it, as every draw does.
        lateral = (o_m - e_rows + g.u_mm).reshape(tried.size, m)[:-1].mean(axis=1)
        vmean = g.v_mm.reshape(tried.size, m)[:-1].mean(axis=1)
        s1 = _root(entries, lateral)
        at_s1 = float(np.interp(s1, entries, lateral))
        nz = rng.standard_normal((2, m))
        nu = g.u_mm[-m:] + nz[0] * 0.5 * (g.u_hi_mm[-m:] - g.u_lo_mm[-m:]) / zq
        nv = g.v_mm[-m:] + nz[1] * 0.5 * (g.v_hi_mm[-m:] - g.v_lo_mm[-m:]) / zq

        # Second call: every draw at that entry, once as drawn and once per input known. Each set is re-aimed
        # along the grid's curve shifted by the set's own mean lateral miss (no search of its own): its lateral
        # and axial values move by the curve's change between s1 and its root.
        sets = [base] + [{**base, c: np.full(n, float(v))} for c, v in (known or {}).items()]
        final = {c: np.concatenate([b[c] for b in sets]) for c in base}
        o_all = final["offset_mm"].astype(float)
        final.update(_aim_columns(o_all, np.full(o_all.size, s1), aware))
        final["indentation_mm"] = np.full(o_all.size, float(indentation_mm))
        f = self.model.predict_columns(final, explain=False)
        noise = np.tile(rng.standard_normal((2, n)), len(sets))  # the surrogate's error, the same in every set
        u = (f.u_mm + noise[0] * 0.5 * (f.u_hi_mm - f.u_lo_mm) / zq).reshape(len(sets), n)
        v = (f.v_mm + noise[1] * 0.5 * (f.v_hi_mm - f.v_lo_mm) / zq).reshape(len(sets), n)
        o_sets, d_sets = o_all.reshape(len(sets), n), final["target_depth_mm"].astype(float).reshape(len(sets), n)
        depth_planned = params.target_depth_mm
        v_s1 = float(np.interp(s1, entries, vmean))
        results = []
        for b in range(len(sets)):
            lat = o_sets[b] - s1 + u[b]
            s = _root(entries, lateral + (float(lat.mean()) - at_s1))
            d_lat = float(np.interp(s, entries, lateral)) - at_s1
            lat = lat + d_lat
            vb = v[b] + (float(np.interp(s, entries, vmean)) - v_s1)
            tip = depth_planned + float(vb.mean())  # insertion depth: where the target is expected to be
            approx_u, approx_v = (0.0, 0.0) if aware else entry_error(case, s, indentation_mm)
            bound = float(np.quantile(np.hypot(np.abs(lat) + approx_u, np.abs(d_sets[b] + vb - tip) + approx_v), level))
            results.append((s, tip, lat, vb, bound, approx_u, approx_v, d_lat))
        s, tip, lat, vb, bound, approx_u, approx_v, d_lat = results[0]
        d = d_sets[0]
        ub = u[0] + d_lat + (s - s1)  # lateral displacement at s: lateral = offset - entry + u
        mag = np.hypot(ub, vb)
        naive_lat = o_m[-m:] - naive_entry + nu
        # The draws were predicted at s1; whether they extrapolate is read where the needle is planned, at s.
        at_s = {c: w[:n] for c, w in final.items()}
        at_s.update(_aim_columns(o_all[:n], np.full(n, s), aware))
        rows, _ = self.model.extrapolation(at_s, explain=False)
        first = np.flatnonzero(rows)[:3]
        return {"entry": s, "tip": tip, "approximation": float(math.hypot(approx_u, approx_v)), "approx_u": approx_u,
                "approx_v": approx_v, "expected": float(np.hypot(lat, d + vb - tip).mean()), "bound": bound,
                "known_bounds": [r[4] for r in results[1:]],
                "motion": float(mag.mean()), "motion_lo": float(np.quantile(mag, (1 - level) / 2)),
                "motion_hi": float(np.quantile(mag, (1 + level) / 2)),
                "disp": (float(ub.mean()), float(vb.mean()), 0.0), "naive_disp": (float(nu.mean()), float(nv.mean()), 0.0),
                "naive_motion": float(np.hypot(nu, nv).mean()),
                "naive_miss": float(np.hypot(naive_lat, base["target_depth_mm"][pick] + nv - depth_planned).mean()),
                "extrapolating": bool(rows.mean() > EXTRAPOLATING_FRACTION), "extrap_share": float(rows.mean()),
                "reasons": [] if first.size == 0 else sorted({r for rs in self.model.extrapolation(
                    {c: w[first] for c, w in at_s.items()})[1] for r in rs})}

    def _entries(self, params: PhantomParams, case: str, aware: bool, k: int) -> np.ndarray:
        """``k`` entries, increasing: over the model's trained entries where it knows them, else those that keep
        the (mean) misalignment inside the case's trained offsets."""
        if aware:
            return np.linspace(*self.model.case_range(case, "entry_mm"), k)
        lo, hi = self.model.case_range(case, "offset_mm")
        return params.offset_mm - np.linspace(hi, lo, k)

    def _aim_explicit(self, params: PhantomParams, base: dict[str, np.ndarray], indentation_mm: float, case: str,
                      aware: bool) -> dict[str, Any]:
        """The aim for one row of known inputs: a fine grid of entries, then the aim and the naive one exactly."""
        o = float(base["offset_mm"][0])
        entries = self._entries(params, case, aware, GRID)
        grid = _tile(base, entries.size)
        grid.update(_aim_columns(np.full(entries.size, o), entries, aware))
        grid["indentation_mm"] = np.full(entries.size, float(indentation_mm))
        g = self.model.predict_columns(grid, explain=False)
        s = _root(entries, o - entries + g.u_mm)
        naive_entry = params.offset_mm
        final = _tile(base, 2)
        aims = np.array([s, naive_entry])
        final.update(_aim_columns(np.full(2, o), aims, aware))
        final["indentation_mm"] = np.full(2, float(indentation_mm))
        f = self.model.predict_columns(final, explain=True)
        uw, vw = 0.5 * (f.u_hi_mm - f.u_lo_mm), 0.5 * (f.v_hi_mm - f.v_lo_mm)
        lat = o - aims + f.u_mm
        d, depth_planned = float(base["target_depth_mm"][0]), params.target_depth_mm
        tip = depth_planned + float(f.v_mm[0])
        approx_u, approx_v = (0.0, 0.0) if aware else entry_error(case, s, indentation_mm)
        return {"entry": s, "tip": tip, "naive_miss": float(math.hypot(lat[1], d + f.v_mm[1] - depth_planned)),
                "approximation": float(math.hypot(approx_u, approx_v)), "approx_u": approx_u, "approx_v": approx_v,
                "expected": float(abs(lat[0])), "bound": float(math.hypot(abs(lat[0]) + uw[0] + approx_u, vw[0] + approx_v)),
                "known_bounds": [], "motion": float(f.motion_mm[0]), "motion_lo": float(f.motion_lo_mm[0]),
                "motion_hi": float(f.motion_hi_mm[0]), "disp": (float(f.u_mm[0]), float(f.v_mm[0]), 0.0),
                "naive_disp": (float(f.u_mm[1]), float(f.v_mm[1]), 0.0),
                "naive_motion": float(f.motion_mm[1]),  # the model's motion output, as ``predict`` gives it
                "extrapolating": bool(f.extrapolating[0]), "extrap_share": float(f.extrapolating[0]),
                "reasons": sorted(f.reasons[0])}  # the plan's aim; the naive aim is only a comparison


def _stated(p: Any, mean: float, sd: float) -> str:
    """An uncertain input as the user states it: ``0.30 +- 0.20``, ``x = 0.0 +- 1.0 mm``."""
    unit = f" {p.unit}" if p.unit else ""
    if p.name == "support_edge":
        return f"x = {mean:.1f} \u00b1 {sd:.1f} mm at the back face"
    return f"{mean:.3g} \u00b1 {sd:.2g}{unit}"


def _prior_source(est: PhantomEstimate, name: str) -> str:
    """``prior`` for the documented default, ``stated`` for one the user gave."""
    default = ((est.friction, est.friction_sd) == (PRIOR_FRICTION, PRIOR_FRICTION_SD) if name == "friction"
               else est.support_edge_sd_mm == PRIOR_SUPPORT_EDGE_SD_MM)
    return "prior" if default else "stated"


def _known(name: str, value: float, unit: str) -> str:
    if name == "support_edge":
        return f"x = {value:.1f} mm at the back face"
    return f"{value:g}{' ' + unit if unit else ''}"


def _over_tolerance(bound: float, tolerance: float, aim: dict[str, Any], inputs: list[dict], narrowing: dict | None) -> str:
    """Why the bound is over the tolerance, naming the input that drives it and what would narrow it."""
    text = f"residual miss bound {bound:.3f} mm exceeds the tolerance {tolerance:g} mm"
    if aim["approximation"] > 0.5 * bound:
        return text + (f", {aim['approximation']:.3f} mm of it because the surrogate models the entry {aim['entry']:+.2f} mm "
                       "from the reference line as the target moved the other way (it does not know the entry position yet)")
    gains = [d for d in inputs if d["sd"] > 0 and d["bound_if_known_mm"] < bound]
    if not gains:
        return text
    top = min(gains, key=lambda d: d["bound_if_known_mm"])
    text += (f"; most of it comes from the {top['label']} ({top['stated']}): known exactly, the bound would be "
             f"{top['bound_if_known_mm']:.3f} mm")
    if top["name"] in WHAT_NARROWS:
        narrowed = narrowing is not None and any(d["name"] == top["name"] and d["narrowed"] for d in narrowing["inputs"])
        text += ("; " if narrowed else "; the test push did not narrow it; " if narrowing else "; ") + \
            f"what narrows it: {WHAT_NARROWS[top['name']]} (plan --measurements)"
    return text


def _aim_columns(target_mm: np.ndarray, entry_mm: np.ndarray, aware: bool) -> dict[str, np.ndarray]:
    """The query columns of a needle at ``entry_mm`` and a target at ``target_mm``: as they are for a model that
    knows the entry, else the target moved by ``-entry_mm`` with the needle on the reference line."""
    if aware:
        return {"offset_mm": np.asarray(target_mm, float), "entry_mm": np.asarray(entry_mm, float)}
    return {"offset_mm": np.asarray(target_mm, float) - entry_mm, "entry_mm": np.zeros(np.size(entry_mm))}


_ENTRY_ERROR: dict | None = None


def entry_error(case: str, entry_mm: float, indentation_mm: float) -> tuple[float, float]:
    """The lateral and depth error of modelling an entry at ``entry_mm`` as the target moved the other way:
    the measured slope per mm of entry for the case (``planner/entry_error.json``, at its indentation), scaled
    linearly with the indentation (the model is linear in it); a case not measured takes the largest slopes."""
    global _ENTRY_ERROR
    if _ENTRY_ERROR is None:
        from fem.io import read_json
        from fem.paths import package_data

        _ENTRY_ERROR = read_json(package_data("planner", "entry_error.json"))
    per_case = _ENTRY_ERROR["per_case"]
    slopes = per_case.get(case) or {k: max(c[k] for c in per_case.values()) for k in ("lateral_per_mm", "depth_per_mm")}
    scale = abs(entry_mm) * indentation_mm / float(_ENTRY_ERROR["indentation_mm"])
    return slopes["lateral_per_mm"] * scale, slopes["depth_per_mm"] * scale


def _entry_point(params: PhantomParams, entry_mm: float) -> np.ndarray:
    """Where an entry ``entry_mm`` from the reference line lies on the skin; beyond the usable area, on the
    reference plane (only for reporting a naive aim that could not be made)."""
    try:
        return phantom_geometry(params.replaced(entry_mm=round(entry_mm, 9))).axis_origin
    except ValueError:
        geom = phantom_geometry(params)
        return geom.axis_origin + entry_mm * geom.lateral


def _root(shifts: np.ndarray, lateral: np.ndarray) -> float:
    """The shift where ``lateral`` (sampled at ``shifts``) crosses zero; the closest end if it does not."""
    sign = np.sign(lateral)
    cross = np.flatnonzero(sign[:-1] * sign[1:] <= 0)
    if cross.size == 0:
        return float(shifts[int(np.argmin(np.abs(lateral)))])
    i = int(cross[np.argmin(np.abs(lateral[cross]))])
    a, b = lateral[i], lateral[i + 1]
    t = 0.0 if a == b else a / (a - b)
    return float(shifts[i] + t * (shifts[i + 1] - shifts[i]))


def _z(level: float) -> float:
    """The standard normal quantile whose central interval holds ``level``."""
    return NormalDist().inv_cdf(0.5 + level / 2)


def _check_indentation(value: Any) -> None:
    check_number("plan", "indentation_mm", value, low=0.0, high=20.0, low_open=True)


_DEFAULT: Planner | None = None


def plan(target: PhantomParams | PhantomEstimate, indentation_mm: float = DEFAULT_INDENTATION_MM, *,
         model: str | Planner | None = None, **kwargs: Any) -> Plan:
    """Plan with the champion (loaded once and kept), a model directory, or a ``Planner``."""
    global _DEFAULT
    if isinstance(model, Planner):
        planner = model
    elif model is not None:
        planner = Planner.load(model)
    else:
        if _DEFAULT is None:
            _DEFAULT = Planner.load()
        planner = _DEFAULT
    return planner.plan(target, indentation_mm, **kwargs)
