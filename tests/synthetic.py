"""Campaign-shaped tables with a known smooth response (no FE runs), shared by the surrogate and planner tests."""

import numpy as np
import pandas as pd

from fem.params import PhantomParams

DEPTHS = np.linspace(0.6, 6.0, 10)


def synthetic_table(n_runs, seed, geometry="cube", support="full", offset=(0.0, 5.0)):
    """Rows of ``n_runs`` runs of 10 load steps each, with 0.2 % multiplicative noise.

    Axial motion grows with the skin/gel modulus ratio, the skin thickness and shallower targets; the
    lateral motion is odd in the offset with full support, and partial support adds a sideways push
    (``0.15`` per mm of indentation), as the FE model shows.
    """
    rng = np.random.default_rng(seed)
    rows = []
    for r in range(n_runs):
        p = PhantomParams(
            geometry=geometry, support=support, target_depth_mm=float(rng.uniform(15, 25)),
            skin_thickness_mm=float(rng.uniform(1, 2)), skin_modulus_mpa=float(np.exp(rng.uniform(np.log(0.05), np.log(5)))),
            target_modulus_mpa=float(np.exp(rng.uniform(np.log(0.05), np.log(5)))), target_diameter_mm=float(rng.uniform(6, 10)),
            offset_mm=float(rng.uniform(*offset)),
        )
        ratio = p.skin_modulus_mpa / (1e-3 * p.gel_modulus_kpa)
        per_mm = 0.16 * ratio**0.2 * np.exp(-(p.target_depth_mm - 20) / 15) * (p.skin_thickness_mm / 1.5) ** 0.5
        side = 0.15 if support == "partial" else 0.0
        for k, d in enumerate(DEPTHS, 1):
            noise = 1 + 0.002 * rng.standard_normal()
            v = per_mm * d * (1 + 0.02 * d) * noise
            u = (0.02 * p.offset_mm + side) * d
            rows.append(p.to_dict() | {
                "key": f"{geometry}{support}{seed}-{r}", "design_index": r, "status": "ok", "step": k,
                "indentation_mm": d, "target_motion_mm": float(np.hypot(u, v)), "target_u_mm": u,
                "target_v_mm": v, "target_w_mm": 0.0, "force_n": 0.1 * ratio**0.3 * d,
            })
    return pd.DataFrame(rows).drop(columns=["schema_version"])
