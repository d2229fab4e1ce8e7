"""Known-answer checks of the FE core on the production mesh, written to runs/reports/verification.json.

    .venv/bin/python scripts/verify_fem.py [--refinements 1 2]

- Sneddon's rigid flat punch: frictionless, all moduli equal, F = 2 a E delta / (1 - nu^2).
- Symmetry: the centred indentor's lateral (u) and out-of-plane (w) target motion against the axial (v).
- Scaling: every modulus times 7 leaves the displacements and multiplies the force by 7.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fem.io import atomic_write_text
from fem.model import simulate
from fem.params import ModelConfig, PhantomParams


def main(refinements=(1.0, 2.0), out: Path = Path("runs/reports/verification.json")) -> dict:
    report: dict = {"sneddon": []}
    E, nu, delta, a = 0.01, 0.3, 6.0, 1.0
    homogeneous = PhantomParams(skin_modulus_mpa=E, target_modulus_mpa=E, gel_modulus_kpa=1e3 * E, poisson_ratio=nu)
    for ref in refinements:
        r = simulate(homogeneous, ModelConfig(friction=0.0, load_steps=2, mesh_refinement=ref))
        exact = 2 * a * E * delta / (1 - nu**2)
        report["sneddon"].append(
            {"refinement": ref, "dofs": r.dofs, "force_n": r.force_n, "sneddon_n": exact, "rel_error": r.force_n / exact - 1,
             "contact_area_mm2": r.final.contact_area_mm2}
        )
    base = simulate(PhantomParams())
    u, v, w = base.final.target_displacement_mm
    report["symmetry"] = {"u_over_v": abs(u) / v, "w_over_v": abs(w) / v, "v_mm": v}
    k = 7.0
    p = PhantomParams()
    scaled = simulate(p.replaced(skin_modulus_mpa=k * p.skin_modulus_mpa, gel_modulus_kpa=k * p.gel_modulus_kpa,
                                 target_modulus_mpa=k * p.target_modulus_mpa))
    report["scaling"] = {
        "factor": k,
        "force_ratio": scaled.force_n / base.force_n,
        "motion_rel_change": scaled.target_motion_mm / base.target_motion_mm - 1,
    }
    atomic_write_text(out, json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refinements", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--out", type=Path, default=Path("runs/reports/verification.json"))
    a = ap.parse_args()
    rep = main(tuple(a.refinements), a.out)
    for s in rep["sneddon"]:
        print(f"Sneddon, refinement {s['refinement']:g} ({s['dofs']:,} DOFs): F = {s['force_n']:.5f} N vs {s['sneddon_n']:.5f} N, {100 * s['rel_error']:+.2f} %")
    print(f"symmetry: |u|/v = {rep['symmetry']['u_over_v']:.1e}, |w|/v = {rep['symmetry']['w_over_v']:.1e}")
    print(f"scaling x{rep['scaling']['factor']:g}: force ratio {rep['scaling']['force_ratio']:.9f}, motion change {rep['scaling']['motion_rel_change']:.1e}")
