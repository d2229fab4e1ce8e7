"""The FE result record: what one run of the model produced, per load step, plus its cost and status."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fem.params import SCHEMA_VERSION, ModelConfig, PhantomParams
from fem.validation import check_choice, check_known_fields, check_schema

MODEL_VERSION = "fem-1.1"
"""Version of the FE model's physics and discretisation; campaign keys include it, so bump it whenever a
change alters results. A change that alters only some phantoms' results records which in ``CHANGES``, and
``model_version_of`` gives the others their earlier version, so that their stored runs stay valid."""
CHANGES = {
    "fem-1.1": ("partial", "partial support: the mesh is refined along the support's cut line on the back face, "
                "where the boundary condition changes (production motion was 7-9 % low)"),
}
"""For each version after fem-1.0: the support whose results it changed, and what changed."""


def model_version_of(params: PhantomParams) -> str:
    """The newest version whose change touches ``params``' phantom (full support: unchanged since fem-1.0)."""
    version = "fem-1.0"
    for v, (support, _) in CHANGES.items():
        if params.support == support:
            version = v
    return version

STATUSES = ("ok", "failed")


def _vec3(name: str, value: Any) -> tuple[float, float, float]:
    vec = tuple(float(x) for x in value)
    if len(vec) != 3:
        raise ValueError(f"StepResult.{name}: got {len(vec)} components; expected 3 (u, v, w)")
    return vec  # type: ignore[return-value]


@dataclass(frozen=True)
class StepResult:
    """One quasi-static load step.

    Displacements are in the image frame: ``u`` lateral in the image plane, ``v`` along the indentor
    axis (positive away from the indentor), ``w`` out of plane. ``target_motion_mm`` is the paper's
    measure: the mean over the tracked target-boundary points of the in-plane magnitude ``sqrt(u^2 + v^2)``.
    """

    indentation_mm: float
    force_n: float
    target_motion_mm: float
    target_motion_3d_mm: float
    target_displacement_mm: tuple[float, float, float]
    centroid_motion_mm: float
    centroid_displacement_mm: tuple[float, float, float]
    contact_nodes: int
    contact_area_mm2: float
    stick_nodes: int
    time_s: float | None = None
    """Time since the indentation started (time-dependent effects: ``viscoelastic``); ``None`` if quasi-static."""
    penetration_mm: float = 0.0
    """How far the indentor has cut into the tissue past the skin's rupture (``rupture``)."""

    def __post_init__(self) -> None:
        for name in ("indentation_mm", "force_n", "target_motion_mm", "target_motion_3d_mm", "centroid_motion_mm", "contact_area_mm2"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("contact_nodes", "stick_nodes"):
            object.__setattr__(self, name, int(getattr(self, name)))
        object.__setattr__(self, "penetration_mm", float(self.penetration_mm))
        if self.time_s is not None:
            object.__setattr__(self, "time_s", float(self.time_s))
        object.__setattr__(self, "target_displacement_mm", _vec3("target_displacement_mm", self.target_displacement_mm))
        object.__setattr__(self, "centroid_displacement_mm", _vec3("centroid_displacement_mm", self.centroid_displacement_mm))

    @property
    def centroid_inplane_mm(self) -> float:
        u, v, _ = self.centroid_displacement_mm
        return math.hypot(u, v)


@dataclass(frozen=True)
class FEResult:
    """The outcome of one FE run: the inputs, every load step, and how it went."""

    params: PhantomParams
    config: ModelConfig
    steps: tuple[StepResult, ...] = ()
    dofs: int = 0
    elements: int = 0
    timings_s: Mapping[str, float] = field(default_factory=dict)
    contact_iterations: tuple[int, ...] = ()
    status: str = "ok"
    failure_reason: str = ""
    model_version: str = MODEL_VERSION
    effect_outputs: Mapping[str, Any] = field(default_factory=dict)
    """What the enabled effects report beside the steps (e.g. ``rupture_indentation_mm``)."""

    def __post_init__(self) -> None:
        check_choice("FEResult", "status", self.status, STATUSES)
        object.__setattr__(self, "dofs", int(self.dofs))
        object.__setattr__(self, "elements", int(self.elements))
        object.__setattr__(self, "steps", tuple(s if isinstance(s, StepResult) else StepResult(**s) for s in self.steps))
        object.__setattr__(self, "timings_s", {k: float(v) for k, v in dict(self.timings_s).items()})
        object.__setattr__(self, "contact_iterations", tuple(int(i) for i in self.contact_iterations))
        if self.status == "ok" and not self.steps:
            raise ValueError("FEResult.steps: a successful run must hold at least one load step")
        if self.status == "failed" and not self.failure_reason:
            raise ValueError("FEResult.failure_reason: a failed run must say why")

    @property
    def final(self) -> StepResult:
        if not self.steps:
            raise ValueError(f"FEResult: the run failed ({self.failure_reason}) and has no load steps")
        return self.steps[-1]

    @property
    def target_motion_mm(self) -> float:
        return self.final.target_motion_mm

    @property
    def force_n(self) -> float:
        return self.final.force_n

    def value_at(self, indentation_mm: float, quantity: str = "target_motion_mm") -> float:
        """A per-step scalar ``quantity`` at ``indentation_mm``, linear between load steps and zero at zero
        indentation; NaN beyond the last step or for a run without steps."""
        if not self.steps:
            return math.nan
        depth = [0.0] + [s.indentation_mm for s in self.steps]
        if indentation_mm > depth[-1] * (1 + 1e-9):
            return math.nan
        values = [0.0] + [float(getattr(s, quantity)) for s in self.steps]
        return float(np.interp(indentation_mm, depth, values))

    @property
    def wall_s(self) -> float:
        return self.timings_s.get("total", math.nan)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": SCHEMA_VERSION,
            "params": self.params.to_dict(),
            "config": self.config.to_dict(),
            "steps": [dataclasses.asdict(s) for s in self.steps],
            "dofs": self.dofs,
            "elements": self.elements,
            "timings_s": dict(self.timings_s),
            "contact_iterations": list(self.contact_iterations),
            "status": self.status,
            "failure_reason": self.failure_reason,
            "model_version": self.model_version,
            "effect_outputs": dict(self.effect_outputs),
        }

    def summary(self) -> dict[str, Any]:
        """The CLI's JSON: headline numbers of the final step first, then every step and the cost."""
        out: dict[str, Any] = {"status": self.status, "failure_reason": self.failure_reason}
        if self.steps:
            f = self.final
            out.update(
                target_motion_mm=f.target_motion_mm,
                target_displacement_mm=list(f.target_displacement_mm),
                target_motion_3d_mm=f.target_motion_3d_mm,
                centroid_displacement_mm=list(f.centroid_displacement_mm),
                force_n=f.force_n,
                indentation_mm=f.indentation_mm,
            )
        out.update(
            steps=[dataclasses.asdict(s) for s in self.steps],
            dofs=self.dofs,
            elements=self.elements,
            wall_s=self.wall_s,
            timings_s=dict(self.timings_s),
            model_version=self.model_version,
            effect_outputs=dict(self.effect_outputs),
            params=self.params.to_dict(),
            config=self.config.to_dict(),
        )
        return out

    def to_json(self, **kwargs: Any) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FEResult:
        check_schema("FEResult", data, SCHEMA_VERSION)
        body = {k: v for k, v in data.items() if k != "schema_version"}
        check_known_fields("FEResult", body, {f.name for f in dataclasses.fields(cls)})
        for key in ("params", "config"):
            if key not in body:
                raise ValueError(f"FEResult.{key}: missing; a result must hold its inputs")
        body["params"] = PhantomParams.from_dict(body["params"])
        body["config"] = ModelConfig.from_dict(body["config"])
        return cls(**body)

    @classmethod
    def from_json(cls, text: str) -> FEResult:
        return cls.from_dict(json.loads(text))
