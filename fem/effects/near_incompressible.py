"""Near-incompressibility: the gel's Poisson ratio up to 0.4999 without volumetric locking.

A displacement formulation locks as ``nu -> 0.5``: the volumetric term ``lambda int div u div v`` asks the
quadratic field to be divergence-free at every quadrature point, more constraints than the mesh can meet.
Here the bulk stiffness beyond the baseline's is enforced on each element's *mean* dilatation only,

    K = K(lambda_0, mu) + sum_e (lambda - lambda_0) V_e  bbar_e^T bbar_e,   bbar_e = (1/V_e) int_e div N,

which is the P2/P0 mixed (u-p) element with its discontinuous pressure condensed out element by element
(the mean-dilatation method, Nagtegaal, Parks & Rice 1974; Hughes 1980's B-bar), stable for quadratic
tetrahedra and symmetric positive definite, so the condensed contact solve is unchanged. ``lambda_0`` is
the phantom's (``poisson_ratio``), so at the baseline value the added term vanishes and the model is the
baseline's exactly. ``scope`` ``all`` applies the ratio to skin and target too.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics


class NearIncompressible(Effect):
    name = "near_incompressible"
    description = "Poisson ratio up to 0.4999 for the gel (mean-dilatation P2/P0 mixed formulation, no locking)"
    parameters = (
        Parameter(name="poisson_ratio", unit="1",
            description="Poisson ratio of the gel (of every material with scope 'all')",
            default=0.495, baseline=0.3, low=0.0, high=0.4999),
        Parameter(name="scope", unit="",
            description="which materials: the gel only, or all",
            default="gel", baseline="gel", choices=("gel", "all")),
    )
    revealed_by = ("force", "boundary case")
    diagnosis = DiagnosisGrid(parameter="poisson_ratio", values=(0.2, 0.35, 0.4, 0.44, 0.47, 0.49, 0.499), fixed={"scope": "gel"})

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return values["poisson_ratio"] == 0.3

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        nu = float(values["poisson_ratio"])
        if nu == physics.phantom.poisson_ratio:
            return physics
        return physics.set(cls.name, gel_poisson_ratio=nu, incompressible_scope=values["scope"])
