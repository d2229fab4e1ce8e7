"""Known-answer checks of the FE core on the production mesh, written to runs/reports/verification.json.

    .venv/bin/python scripts/verify_fem.py [--refinements 1 2]

- Sneddon's rigid flat punch: frictionless, all moduli equal, F = 2 a E delta / (1 - nu^2).
- Symmetry: the centred indentor's lateral (u) and out-of-plane (w) target motion against the axial (v).
- Scaling: every modulus times 7 leaves the displacements and multiplies the force by 7.

    .venv/bin/python scripts/verify_fem.py --rounded [--refinements 0.7071 1]

- The rounded rim (effect ``indentor_edge``, edge radii 0.5 and 0.25 mm) against Sneddon's axisymmetric punch at
  the depth where its contact radius is 0.9 R; written to runs/reports/verification_rounded_punch.json.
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


def rounded(refinements=(0.7071, 1.0), out: Path = Path("runs/reports/verification_rounded_punch.json")) -> list[dict]:
    from fem.indentor import sneddon_rounded_punch

    E, nu, R = 0.01, 0.3, 1.0
    homogeneous = PhantomParams(skin_modulus_mpa=E, target_modulus_mpa=E, gel_modulus_kpa=1e3 * E, poisson_ratio=nu)
    rows = []
    for ref in refinements:
        for rho in (0.5, 0.25):
            depth, force = sneddon_rounded_punch(0.9 * R, R, rho, E / (1 - nu**2))
            effects = [{"name": "indentor_edge", "params": {"edge_radius_mm": rho}}]
            r = simulate(homogeneous, ModelConfig(friction=0.0, load_steps=2, indentation_mm=depth, mesh_refinement=ref, effects=effects))
            rows.append({"refinement": ref, "edge_radius_mm": rho, "depth_mm": depth, "dofs": r.dofs, "force_n": r.force_n,
                         "sneddon_n": force, "rel_error": r.force_n / force - 1})
    atomic_write_text(out, json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refinements", type=float, nargs="+", help="default 1 2 (with --rounded: 0.7071 1)")
    ap.add_argument("--rounded", action="store_true", help="only the rounded rim against Sneddon's axisymmetric punch")
    ap.add_argument("--out", type=Path, help="default runs/reports/verification.json (with --rounded: verification_rounded_punch.json)")
    a = ap.parse_args()
    if a.rounded:
        for s in rounded(tuple(a.refinements or (0.7071, 1.0)), a.out or Path("runs/reports/verification_rounded_punch.json")):
            print(f"rounded rim {s['edge_radius_mm']:g} mm, refinement {s['refinement']:g} ({s['dofs']:,} DOFs), depth "
                  f"{s['depth_mm']:.4f} mm: F = {s['force_n']:.5f} N vs Sneddon {s['sneddon_n']:.5f} N, {100 * s['rel_error']:+.2f} %")
        raise SystemExit(0)
    rep = main(tuple(a.refinements or (1.0, 2.0)), a.out or Path("runs/reports/verification.json"))
    for s in rep["sneddon"]:
        print(f"Sneddon, refinement {s['refinement']:g} ({s['dofs']:,} DOFs): F = {s['force_n']:.5f} N vs {s['sneddon_n']:.5f} N, {100 * s['rel_error']:+.2f} %")
    print(f"symmetry: |u|/v = {rep['symmetry']['u_over_v']:.1e}, |w|/v = {rep['symmetry']['w_over_v']:.1e}")
    print(f"scaling x{rep['scaling']['factor']:g}: force ratio {rep['scaling']['force_ratio']:.9f}, motion change {rep['scaling']['motion_rel_change']:.1e}")
