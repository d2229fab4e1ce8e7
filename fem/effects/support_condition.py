"""How the phantom is held on its back face (cube) or base (hemisphere).

- ``bonded`` (baseline): the supported part of the face cannot move.
- ``sliding``: frictionless on the support: the normal displacement is held, the tangential ones are free;
  the in-plane rigid-body modes are held by pinning the face's centre (both tangents) and one more node
  (one tangent), which carry only the net tangential load (zero for the indentor's normal push). Only where
  the indentor pushes towards the support (the cube): the hemisphere is indented parallel to its base, so a
  frictionless base cannot hold it.
- ``partial``: part of the face is freed, as in the paper's second case (``removed_fraction`` of its area);
  the same as ``PhantomParams(support="partial")``.
- ``foundation``: the face rests on an elastic (Winkler) foundation of ``stiffness`` N/mm per mm^2, in all
  three directions; ``stiffness -> inf`` is bonded.

``sliding`` and ``foundation`` act on the supported part of the face, so they also apply to a partial
support given in ``PhantomParams``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics

MODES = ("bonded", "sliding", "partial", "foundation")


class SupportCondition(Effect):
    name = "support_condition"
    description = "how the back face is held: bonded, sliding (frictionless), partly removed, or on an elastic foundation"
    parameters = (
        Parameter(name="mode", unit="",
            description="bonded, sliding, partial or foundation",
            default="sliding", baseline="bonded", choices=MODES),
        Parameter(name="removed_fraction", unit="1",
            description="freed fraction of the face's area (mode 'partial')",
            default=0.5, baseline=0.5, low=0.05, high=0.9),
        Parameter(name="stiffness", unit="N/mm^3",
            description="foundation stiffness per unit area (mode 'foundation')",
            default=1e-3, baseline=math.inf, low=1e-9, high=math.inf),
    )
    revealed_by = ("boundary case", "large indentation")
    diagnosis = DiagnosisGrid(parameter="stiffness", values=(1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2), fixed={"mode": "foundation"})

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return values["mode"] == "bonded" or (values["mode"] == "foundation" and math.isinf(values["stiffness"]))

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        mode, p = values["mode"], physics.phantom
        if mode == "partial":
            if p.support == "partial" and p.support_removed_fraction != values["removed_fraction"]:
                raise ValueError(
                    f"effect 'support_condition': removed_fraction {values['removed_fraction']:g} contradicts "
                    f"PhantomParams.support_removed_fraction {p.support_removed_fraction:g}; give it in one place"
                )
            return physics.set(cls.name, phantom=p.replaced(support="partial", support_removed_fraction=values["removed_fraction"]))
        if mode == "sliding" and p.geometry == "hemisphere":
            raise ValueError(
                "effect 'support_condition': mode 'sliding' cannot hold the hemisphere, which is indented parallel "
                "to its base (nothing would resist the push); use 'bonded', 'partial' or 'foundation'"
            )
        if mode == "foundation" and math.isinf(values["stiffness"]):
            mode = "bonded"
        if mode != "foundation":
            return physics.set(cls.name, support_mode=mode)
        # Nothing held; the springs are a boundary term on the supported facets (the stiffness extension point).
        return physics.set(cls.name, support_mode="free").add_stiffness(cls.name, Foundation(float(values["stiffness"])))


class Foundation:
    """The elastic foundation's springs on the supported facets, as a stiffness term (``Physics.add_stiffness``)."""

    def __init__(self, stiffness: float) -> None:
        self.stiffness = stiffness

    def __call__(self, pm, basis, physics):  # noqa: ANN001, ANN204 - a PhantomMesh, a skfem Basis, a Physics
        from fem.springs import foundation_matrix  # deferred: the declarations load with fem.params, before scikit-fem

        return foundation_matrix(pm.mesh, basis.elem, pm.support_facets, self.stiffness)
