"""Viscoelastic gel: Prony-series relaxation, driven at a constant indentation speed, then held.

The gel's relaxation modulus is ``E(t) = E_inf (1 + sum_i (g_i / g_inf) exp(-t / tau_i))`` with
``g_inf = 1 - sum_i g_i``: the phantom's ``gel_modulus_kpa`` is the relaxed (long-term) modulus, so
infinitely slow loading gives the baseline's elastic answer and the instantaneous modulus is
``E_inf / g_inf``. Skin and target stay elastic. The indentor advances at ``speed_mm_s`` to the
indentation (``ModelConfig.load_steps`` equal time steps, the paper's 2 mm/s by default) and is then held for
``hold_s`` (the paper's Fig. 7 records 4 s: 3 s of travel and 1 s of hold); every step's ``time_s`` is
reported.

The hereditary integral is carried on nodal force vectors (``fem.prony``); the history enters each step's
contact solve as a displacement offset (``fem.condensed``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fem.effects.base import DiagnosisGrid, Effect, Parameter, Physics


class Viscoelastic(Effect):
    name = "viscoelastic"
    description = "Prony-series relaxation of the gel, indented at a constant speed and then held (time series)"
    parameters = (
        Parameter(name="g1", unit="1",
            description="relative modulus of the first relaxing branch",
            default=0.5, baseline=0.0, low=0.0, high=0.95),
        Parameter(name="tau1_s", unit="s",
            description="relaxation time of the first branch",
            default=1.0, baseline=1.0, low=1e-3, high=1e4),
        Parameter(name="g2", unit="1",
            description="relative modulus of the second branch (0: one term)",
            default=0.0, baseline=0.0, low=0.0, high=0.95),
        Parameter(name="tau2_s", unit="s",
            description="relaxation time of the second branch",
            default=10.0, baseline=10.0, low=1e-3, high=1e4),
        Parameter(name="speed_mm_s", unit="mm/s",
            description="indentation speed",
            default=2.0, baseline=2.0, low=1e-4, high=1e3),
        Parameter(name="hold_s", unit="s",
            description="hold at the final indentation after the travel",
            default=1.0, baseline=1.0, low=0.0, high=600.0),
    )
    revealed_by = ("time series", "force")
    diagnosis = DiagnosisGrid(parameter="g1", values=(0.1, 0.25, 0.4, 0.55, 0.7, 0.85), fixed={"tau1_s": 1.0})
    cost = "stepped"

    @classmethod
    def is_baseline(cls, values: Mapping[str, Any]) -> bool:
        return values["g1"] == 0.0 and values["g2"] == 0.0

    @classmethod
    def apply(cls, physics: Physics, values: Mapping[str, Any]) -> Physics:
        g = [(values["g1"], values["tau1_s"]), (values["g2"], values["tau2_s"])]
        total = sum(gi for gi, _ in g)
        if total >= 0.99:
            raise ValueError(
                f"effect 'viscoelastic': g1 + g2 = {total:g}; allowed: < 0.99 (the relaxed modulus fraction "
                "1 - g1 - g2 must stay positive)"
            )
        prony = tuple((float(gi), float(ti)) for gi, ti in g if gi > 0.0)
        return physics.set(cls.name, prony=prony, speed_mm_s=float(values["speed_mm_s"]), hold_s=float(values["hold_s"]))
