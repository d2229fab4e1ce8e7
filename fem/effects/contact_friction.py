"""Indentor/skin contact law: frictionless, Coulomb with a coefficient, or bonded (no slip once in contact).

The baseline is Coulomb with ``ModelConfig.friction`` (0.1, the paper's value). The contact solver
(``fem.contact``) already handles all three laws; this effect only chooses one, so that the contact law is
a parameter a diagnosis can fit like any other.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fem.effects.base import Effect, Parameter, Physics

LAWS = ("frictionless", "coulomb", "bonded")


class ContactFriction(Effect):
    name = "contact_friction"
    description = "contact law between the rigid indentor and the skin: frictionless, Coulomb, or bonded (stick)"
    parameters = (
        Parameter("law", "", "frictionless, coulomb (with the coefficient) or bonded", "coulomb", "coulomb", choices=LAWS),
        Parameter("coefficient", "1", "Coulomb friction coefficient (law 'coulomb')", 0.1, 0.1, 0.0, 2.0),
    )
    revealed_by = ("force", "misalignment")

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return values["law"] == "coulomb" and values["coefficient"] == 0.1

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        law = values["law"]
        mu = {"frictionless": 0.0, "bonded": math.inf}.get(law, values["coefficient"])
        return physics.set(cls.name, friction=float(mu))
