"""Measurement files with a known truth, for testing ``compare`` and ``diagnose``: the truth writes only
the measurements, never its label.

The truth is the FE model on a finer mesh than the diagnosis's (``mesh_refinement``), with the baseline's
uncertain parameters perturbed (each drawn from its prior, :data:`validation.fitting.NUISANCE`, clipped at
two sds), optionally one physical effect on, and the paper's set-up of noise: ``repeats`` repetitions per
condition, each with its own indentor-position error (``jitter_mm``: the depth actually reached) and a
tracking error (``noise_mm``) on the motion; the indentor force is recorded too (a load cell's noise
``force_noise_n``, the same repeat's jitter; ``None``: no force column). The conditions: ``phantoms``
(geometry, support, offset) times ``depths_mm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fem.params import EffectSpec, ModelConfig, PhantomParams
from validation.fitting import NUISANCE, Nuisance

PHANTOMS: tuple[tuple[str, str, float], ...] = (
    ("cube", "full", 0.0), ("cube", "full", 3.0), ("cube", "partial", 0.0), ("hemisphere", "full", 0.0))
DEPTHS_MM: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)


@dataclass(frozen=True)
class Truth:
    """What a synthetic experiment hides."""

    hidden: EffectSpec | tuple[EffectSpec, ...] | None
    """The effect (or effects, applied together) the truth has; ``None``: none."""
    seed: int
    mesh_refinement: float = 1.5
    phantoms: tuple[tuple[str, str, float], ...] = PHANTOMS
    depths_mm: tuple[float, ...] = DEPTHS_MM
    repeats: int = 3
    noise_mm: float = 0.004
    jitter_mm: float = 0.03
    force_noise_n: float | None = 0.005
    """The load cell's noise (sd, N): 0.05 % of a 10 N cell's range."""
    perturbed: tuple[Nuisance, ...] = NUISANCE
    base: PhantomParams = field(default_factory=PhantomParams)

    def __post_init__(self) -> None:
        for name in ("noise_mm", "jitter_mm", "force_noise_n"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"Truth.{name}: got {value!r}; allowed: a finite number >= 0"
                                 + (" (or None: no force column)" if name == "force_noise_n" else ""))

    @property
    def effects(self) -> tuple[EffectSpec, ...]:
        return () if self.hidden is None else self.hidden if isinstance(self.hidden, tuple) else (self.hidden,)

    def perturbation(self) -> dict[str, float]:
        """Each uncertain parameter's shift in prior sds (from the seed: reproducible)."""
        rng = np.random.default_rng([self.seed, 7919])
        return {nu.field: float(np.clip(rng.standard_normal(), -2.0, 2.0)) for nu in self.perturbed}

    def phantom(self, geometry: str, support: str, offset_mm: float) -> PhantomParams:
        from fem.params import DEFAULT_TARGET_DEPTH_MM

        p = self.base.replaced(geometry=geometry, support=support, offset_mm=offset_mm,
                               target_depth_mm=self.base.target_depth_mm if self.base.geometry == geometry and
                               self.base.target_depth_mm is not None else DEFAULT_TARGET_DEPTH_MM[geometry])
        shifts = self.perturbation()
        for nu in self.perturbed:
            if nu.applies(p):
                p = nu.shifted(p, shifts[nu.field])
        return p


def _truth_predictor(truth: Truth, cache: Any = None) -> Any:
    from validation.predict import Predictor

    cfg = ModelConfig(mesh_refinement=truth.mesh_refinement,
                      effects=truth.effects)
    return Predictor(config=cfg, kind="fe", cache=cache)


def truth_jobs(truth: Truth) -> list[tuple[PhantomParams, ModelConfig]]:
    """The FE runs ``measurements(truth)`` makes (for :func:`validation.predict.prefetch`)."""
    pred = _truth_predictor(truth)
    deepest = max(truth.depths_mm) + 4 * truth.jitter_mm
    return [(truth.phantom(*ph), pred._fe_config(deepest)) for ph in truth.phantoms]


def measurements(truth: Truth, cache: Any = None) -> pd.DataFrame:
    """The measurement table of ``truth`` (its FE runs kept in ``cache``, a result store directory)."""
    pred = _truth_predictor(truth, cache)
    rng = np.random.default_rng(truth.seed)
    load_cell = np.random.default_rng([truth.seed, 104729])  # its own stream: the motion's draws do not depend on it
    deepest = max(truth.depths_mm) + 4 * truth.jitter_mm
    rows = []
    for geo, sup, off in truth.phantoms:
        curve, _ = pred.curve(truth.phantom(geo, sup, off), [deepest])
        for d in truth.depths_mm:
            for k in range(1, truth.repeats + 1):
                reached = max(d + rng.normal(0.0, truth.jitter_mm), 0.0)
                motion = float(curve.at(np.array([reached]))[0]) + rng.normal(0.0, truth.noise_mm)
                row = {"condition": f"{geo}-{sup}-off{off:g}-{d:g}mm", "geometry": geo, "support": sup,
                       "indentation_mm": d, "repeat": k, "target_motion_mm": max(motion, 0.0), "offset_mm": off}
                if truth.force_noise_n is not None:
                    row["force_n"] = float(curve.at(np.array([reached]), "force_n")[0]) + load_cell.normal(0.0, truth.force_noise_n)
                rows.append(row)
    return pd.DataFrame(rows)


def write_measurements(path: str | Path, truth: Truth, cache: Any = None) -> Path:
    """Write ``measurements(truth)`` to ``path`` (CSV, atomically): the file holds no trace of the truth."""
    from fem.io import atomic_write_text

    return atomic_write_text(path, measurements(truth, cache).to_csv(index=False))


def main(argv: list[str] | None = None) -> int:
    """``python -m validation.synthetic --hidden NAME:k=v,... --seed N --out M.csv``: a measurement file
    with that effect hidden (``--hidden none``: none), for trying ``compare`` and ``diagnose``."""
    import argparse

    from fem.cli import parse_effect
    from validation.predict import default_cache

    ap = argparse.ArgumentParser(prog="python -m validation.synthetic", description=main.__doc__)
    ap.add_argument("--hidden", default="none", help="the effect the truth has, as for simulate --effect (default none)")
    ap.add_argument("--seed", type=int, default=0, help="noise, jitter and the perturbation of the phantom's parameters")
    ap.add_argument("--out", required=True, metavar="M.csv")
    ap.add_argument("--mesh-refinement", type=float, default=Truth.mesh_refinement)
    ap.add_argument("--force-noise-n", type=float, default=Truth.force_noise_n,
                    help=f"the load cell's noise (default {Truth.force_noise_n} N; a negative value: no force column)")
    ap.add_argument("--cache", default=str(default_cache().parent / "truth"), help="result store for the truth's FE runs")
    args = ap.parse_args(argv)
    try:
        hidden = None if args.hidden == "none" else EffectSpec.from_dict(parse_effect(args.hidden))
        truth = Truth(hidden, args.seed, mesh_refinement=args.mesh_refinement,
                      force_noise_n=None if args.force_noise_n < 0 else args.force_noise_n)
        path = write_measurements(args.out, truth, args.cache)
    except ValueError as exc:
        ap.error(str(exc))
    print(f"wrote {path}: {len(truth.phantoms) * len(truth.depths_mm)} conditions x {truth.repeats} repeats")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
