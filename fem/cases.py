"""The paper's three experimental cases as phantoms (op den Buijs, Abayazid, de Korte, Misra, "Target Motion
Predictions for Pre-operative Planning during Needle-Based Interventions", section II-C and Fig. 4).

- Case 1: the cubic phantom, indented in the middle of the skin face, its back side fully supported.
- Case 2: the same cube with the back support partly removed (a change of boundary condition). The paper
  does not say how much was removed; we keep ``PhantomParams``' default removed fraction.
- Case 3: the hemispherical phantom, indented horizontally at 20 mm height (``fem.params``' hemisphere).

Everything else is the paper's baseline, i.e. ``PhantomParams``' defaults.
"""

from __future__ import annotations

from fem.params import PhantomParams

CASE_LABELS: dict[str, str] = {
    "cube_full": "case 1: cube, full support",
    "cube_partial": "case 2: cube, partial support",
    "hemisphere": "case 3: hemisphere",
}
"""Readable names of the cases, for tables and figure legends."""


def paper_cases() -> dict[str, PhantomParams]:
    """The phantoms of the paper's cases 1, 2 and 3, keyed as in ``CASE_LABELS`` and in that order."""
    return {
        "cube_full": PhantomParams(geometry="cube", support="full"),
        "cube_partial": PhantomParams(geometry="cube", support="partial"),
        "hemisphere": PhantomParams(geometry="hemisphere", support="full"),
    }
