"""Indentor/skin contact law: frictionless, Coulomb with a coefficient, or bonded (no slip once in contact).

The baseline is Coulomb with ``ModelConfig.friction`` (0.1, the paper's value). The contact solver
(``fem.contact``) already handles all three laws; this effect only chooses one, so that the contact law is
a parameter a diagnosis can fit like any other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics
from fem.physics import DEFAULT_FRICTION

LAWS = ("frictionless", "coulomb", "bonded")


class ContactFriction(Effect):
    name = "contact_friction"
    description = "contact law between the rigid indentor and the skin: frictionless, Coulomb, or bonded (stick)"
    parameters = (
        Parameter(name="law", unit="",
            description="frictionless, coulomb (with the coefficient) or bonded",
            default="coulomb", baseline="coulomb", choices=LAWS),
        Parameter(name="coefficient", unit="1",
            description="Coulomb friction coefficient (law 'coulomb')",
            default=0.1, baseline=0.1, low=0.0, high=2.0),
    )
    revealed_by = ("force", "misalignment")
    diagnosis = DiagnosisGrid(parameter="coefficient", values=(0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 2.0, math.inf),
                              fixed={"law": "coulomb"}, axis="ratio", choices={math.inf: {"law": "bonded"}})
    """The coefficient from frictionless (0) to bonded (no limit: the stick law, a point of the grid like any value),
    interpolated in mu / (1 + mu)."""

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return values["law"] == "coulomb" and values["coefficient"] == 0.1

    @classmethod
    def conflicts(cls, config: Any, names: tuple[str, ...]) -> list[str]:
        out = super().conflicts(config, names)
        if config.friction != DEFAULT_FRICTION:  # the contact law in two places: say which one wins
            out.append(f"friction {config.friction!r} and the 'contact_friction' effect both set the contact law; give it in one place")
        return out

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        law = values["law"]
        mu = {"frictionless": 0.0, "bonded": math.inf}.get(law, values["coefficient"])
        return physics.set(cls.name, friction=float(mu))
