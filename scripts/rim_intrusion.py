"""How far the skin outside the contact zone passes into the indentor, in the linear model or with effects.

    .venv/bin/python scripts/rim_intrusion.py [--case hemisphere] [--depths 0.3 2 6] [--effect large_deformation]

The contact zone holds the outer-surface facets wholly under the indentor's face at rest; surface nodes
outside it that end inside the indentor (within its radius, above its face) are held by nothing: nodes of
facets at the rim that the zone leaves out (the hemisphere's rim vertices lie up to 1e-4 R off r = R, beyond
the zone's tolerance), or skin drawn in from beside the rim in large
deformation. Prints, at each depth, how many of each there are and the deepest (``fem.effects.
large_deformation.RimIntrusion``; large-deformation runs also report it per load step as ``rim_intrusion_mm``).
In the linear model the second is only a sign that the displacements are no longer small; the first is a
flaw of the mesh at rest.
"""

from __future__ import annotations

import argparse

import numpy as np

from fem.cases import paper_cases
from fem.contact_zone import contact_zone
from fem.effects.large_deformation import RimIntrusion
from fem.model import solve
from fem.params import ModelConfig


def main(case: str, depths: list[float], effects: list[str]) -> list[dict]:
    if "gravity" in effects:
        raise SystemExit("--effect: got 'gravity'; allowed: effects that leave the face where it first touches "
                         "(with a preload the face moves with the skin; large-deformation runs report it themselves)")
    out = []
    for depth in depths:
        config = ModelConfig(indentation_mm=depth, effects=[{"name": e} for e in effects])
        sol = solve(paper_cases()[case], config)
        zone = contact_zone(sol.mesh, sol.basis, config.element_order, depth)
        meter = RimIntrusion(sol.mesh, sol.basis, zone)
        d = meter.depths(sol.displacement.T, depth)
        g = sol.mesh.geometry
        at_rest = g.radial_distance(meter.x0) < g.indentor_radius_mm  # under the face already in the reference state
        row = {"case": case, "indentation_mm": depth, "effects": effects}
        r0 = g.radial_distance(meter.x0) / g.indentor_radius_mm
        for key, pick in (("under_face_at_rest", at_rest), ("drawn_in", ~at_rest)):
            inside = pick & (d > 0)
            row[key] = {"nodes": int(inside.sum()), "deepest_mm": float(max(d[pick].max(initial=0.0), 0.0)),
                        "reference_radii": [float(r0[inside].min(initial=np.inf)), float(r0[inside].max(initial=0.0))]}
        held_not = at_rest & (g.initial_gap(meter.x0) < depth)  # under the face at rest, reachable, not in the zone
        print(f"{case}, {depth:g} mm{', ' + ', '.join(effects) if effects else ' (linear)'}: outside the contact zone and "
              f"inside the indentor, {row['under_face_at_rest']['nodes']} nodes under the face at rest (the deepest "
              f"{row['under_face_at_rest']['deepest_mm']:.4f} mm) and {row['drawn_in']['nodes']} drawn in from beside the "
              f"rim (the deepest {row['drawn_in']['deepest_mm']:.4f} mm; a large-displacement measure); "
              + (f"{int(held_not.sum())} surface nodes lie under the face at rest outside the zone, the nearest to the "
                 f"axis at {r0[held_not].min():.2f} R" if held_not.any() else "no surface node lies under the face at "
                 "rest outside the zone"), flush=True)
        row["unheld_under_face"] = int(held_not.sum())
        out.append(row)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="hemisphere", choices=sorted(paper_cases()))
    ap.add_argument("--depths", type=float, nargs="+", default=[0.3, 2.0, 6.0])
    ap.add_argument("--effect", action="append", default=[], help="an effect to switch on (repeatable)")
    a = ap.parse_args()
    main(a.case, a.depths, a.effect)
