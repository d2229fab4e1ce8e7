"""How far the skin outside the contact zone passes into the indentor, in the linear model or with effects.

    .venv/bin/python scripts/rim_intrusion.py [--case hemisphere] [--depths 0.3 2 6] [--effect large_deformation]
                                              [--rim-tolerance 1e-3]

The contact zone holds the outer-surface facets wholly under the indentor's face at rest; surface nodes
outside it that end inside the indentor (within its radius, above its face) are held by nothing: nodes of
facets at the rim that the zone leaves out (the hemisphere's rim vertices lie up to 3e-6 R off r = R, beyond
the zone's tolerance), or skin drawn in from beside the rim in large
deformation. Prints, at each depth, how many of each there are and the deepest (``fem.effects.
large_deformation.RimIntrusion``; large-deformation runs also report it per load step as ``rim_intrusion_mm``).
In the linear model the second is only a sign that the displacements are no longer small; the first is a
flaw of the zone at rest. ``--rim-tolerance 1e-3`` reruns with the hemisphere's rim facets taken into the zone
(motion and force are printed, to compare with a run at the model's tolerance).
"""

from __future__ import annotations

import argparse

import numpy as np

import fem.contact_zone
from fem.cases import paper_cases
from fem.contact_zone import contact_zone
from fem.effects import resolve_physics
from fem.indentor import edge_setback
from fem.errors import FEError
from fem.mesh import mesh_phantom
from fem.contact_zone import RimIntrusion
from fem.model import solve
from fem.params import ModelConfig


def rim_spread(case: str) -> float:
    """The largest ``|r / R - 1|`` of the outer-surface vertices within 1e-3 R of the rim circle (meshing only)."""
    pm = mesh_phantom(paper_cases()[case], ModelConfig().mesh_refinement)
    g = pm.geometry
    r = g.radial_distance(pm.mesh.p[:, np.unique(pm.mesh.facets[:, pm.surface_facets])].T) / g.indentor_radius_mm
    off = np.abs(r - 1.0)
    return float(off[off < 1e-3].max(initial=0.0))


def main(case: str, depths: list[float], effects: list[str]) -> list[dict]:
    if "gravity" in effects:
        raise SystemExit("--effect: got 'gravity'; allowed: effects that leave the face where it first touches "
                         "(with a preload the face moves with the skin; large-deformation runs report it themselves)")
    print(f"{case}: rim vertices up to {rim_spread(case):.1e} R off r = R; the zone's tolerance "
          f"{fem.contact_zone.RIM_TOLERANCE:g}", flush=True)
    out = []
    for depth in depths:
        config = ModelConfig(indentation_mm=depth, effects=[{"name": e} for e in effects])
        try:
            sol = solve(paper_cases()[case], config)
        except FEError as exc:
            reached = getattr(getattr(exc, "partial", None), "steps", ())
            print(f"{case}, {depth:g} mm: failed{f' after {reached[-1].indentation_mm:g} mm' if reached else ''}: "
                  f"{str(exc).split('. ')[0]}", flush=True)
            continue
        edge = resolve_physics(paper_cases()[case], config).indentor_edge_radius_mm
        zone = contact_zone(sol.mesh, sol.basis, config.element_order, depth, edge)
        meter = RimIntrusion(sol.mesh, sol.basis, zone, edge)
        d = meter.depths(sol.displacement.T, depth)
        g = sol.mesh.geometry
        r0 = g.radial_distance(meter.x0) / g.indentor_radius_mm
        at_rest = r0 < 1.0  # under the face already in the reference state
        reach = g.initial_gap(meter.x0) + edge_setback(r0 * g.indentor_radius_mm, g.indentor_radius_mm, edge) - zone.depth_offset
        held_not = at_rest & (reach < depth)  # under the face at rest, reachable, not in the zone
        row = {"case": case, "indentation_mm": depth, "effects": effects, "target_motion_mm": sol.result.final.target_motion_mm,
               "force_n": sol.result.final.force_n, "unheld_under_face": int(held_not.sum())}
        for key, pick in (("under_face_at_rest", at_rest), ("drawn_in", ~at_rest)):
            row[key] = {"nodes": int((pick & (d > 0)).sum()), "deepest_mm": float(max(d[pick].max(initial=0.0), 0.0))}
        print(f"{case}, {depth:g} mm{', ' + ', '.join(effects) if effects else ' (linear)'}: motion "
              f"{row['target_motion_mm']:.4f} mm, force {row['force_n']:.4f} N; outside the contact zone and "
              f"inside the indentor, {row['under_face_at_rest']['nodes']} nodes under the face at rest (the deepest "
              f"{row['under_face_at_rest']['deepest_mm']:.4f} mm) and {row['drawn_in']['nodes']} drawn in from beside the "
              f"rim (the deepest {row['drawn_in']['deepest_mm']:.4f} mm; a large-displacement measure); "
              + (f"{row['unheld_under_face']} surface nodes lie under the face at rest outside the zone, the nearest to "
                 f"the axis at {r0[held_not].min():.2f} R" if held_not.any() else "no surface node lies under the face at "
                 "rest outside the zone"), flush=True)
        out.append(row)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="hemisphere", choices=sorted(paper_cases()))
    ap.add_argument("--depths", type=float, nargs="+", default=[0.3, 2.0, 6.0])
    ap.add_argument("--effect", action="append", default=[], help="an effect to switch on (repeatable)")
    ap.add_argument("--rim-tolerance", type=float, default=None,
                    help="the contact zone's rim tolerance for these runs (default: the model's, "
                         "fem.contact_zone.RIM_TOLERANCE); 1e-3 takes the hemisphere's rim facets in")
    a = ap.parse_args()
    if a.rim_tolerance is not None:
        if not 0.0 <= a.rim_tolerance < 0.1:
            raise SystemExit(f"--rim-tolerance: got {a.rim_tolerance!r}; allowed: 0 <= value < 0.1 (relative to R)")
        fem.contact_zone.RIM_TOLERANCE = a.rim_tolerance
    main(a.case, a.depths, a.effect)
