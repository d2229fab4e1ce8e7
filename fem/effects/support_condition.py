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

import numpy as np
import scipy.sparse as sp
from skfem import BilinearForm, FacetBasis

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
        return physics.set(cls.name, support_mode=mode, foundation_stiffness=float(values["stiffness"]))


def foundation_matrix(mesh, element, facets: np.ndarray, stiffness: float) -> sp.csr_matrix:  # noqa: ANN001
    """Winkler springs ``k int_support u . v ds`` on ``facets`` (interleaved vector DOFs ``3 s + i``)."""
    fb = FacetBasis(mesh, element, facets=facets, intorder=4)

    @BilinearForm
    def mass(u, v, w):  # noqa: ANN001, ANN202
        return u * v

    m = mass.assemble(fb).tocsr()
    return stiffness * sp.kron(m, sp.identity(3), format="csr")


def sliding_fixed_dofs(basis, support_facets: np.ndarray, normal_component: int) -> np.ndarray:  # noqa: ANN001
    """Vector DOFs held for a frictionless support: every normal component, plus the rigid-mode pins."""
    nodes = basis.get_dofs(support_facets).all()
    x = basis.doflocs[:, nodes]
    tangents = [i for i in range(3) if i != normal_component]
    centre = x.mean(axis=1)
    d = np.linalg.norm(x - centre[:, None], axis=0)
    pin = nodes[np.argmin(d)]
    # The second pin: the node furthest along the first tangent from the first, holding the second tangent.
    second = nodes[np.argmax(x[tangents[0]] - x[tangents[0], np.argmin(d)])]
    fixed = [3 * nodes + normal_component, [3 * pin + tangents[0], 3 * pin + tangents[1], 3 * second + tangents[1]]]
    return np.unique(np.concatenate([np.asarray(f, dtype=np.int64) for f in fixed]))
