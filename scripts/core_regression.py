"""Every FE output of 15 configurations x cube and hemisphere on the coarse mesh, to compare two revisions.

    python scripts/core_regression.py run OUT.json [--refinement 0.5]     # on each revision (git worktree)
    python scripts/core_regression.py diff BEFORE.json AFTER.json

The configurations: the baseline, large deformation (rounded rim), rupture by force and by skin strain, each
with large deformation too, viscoelastic alone and with rupture, gravity alone, with rupture at a skin strain
and with large deformation, interface slip, near incompressibility, an elastic foundation, bonded contact.
``diff`` prints, per configuration, the largest relative difference of every step's motion, force,
displacement, penetration, contact nodes and time, and of every effect output, whether the iteration counts
and the outputs' keys agree, and a failed run's message on both sides.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from fem.model import simulate
from fem.params import ModelConfig, PhantomParams

SS = {"threshold_n": math.inf, "strain_threshold": 0.3, "residual_fraction": 0.5}
CASES = {
 "base": [], "ld": [{"name":"large_deformation"}, {"name":"indentor_edge"}],
 "rupt": [{"name":"rupture","params":{"threshold_n":0.3,"residual_fraction":0.5}}],
 "rupt_ss": [{"name":"rupture","params":SS}],
 "ld_rupt": [{"name":"large_deformation"}, {"name":"indentor_edge"}, {"name":"rupture","params":{"threshold_n":0.3,"residual_fraction":0.5}}],
 "ld_rupt_ss": [{"name":"large_deformation"}, {"name":"indentor_edge"}, {"name":"rupture","params":SS}],
 "visco": [{"name":"viscoelastic","params":{"g1":0.5,"tau1_s":1.0,"hold_s":1.0}}],
 "visco_rupt": [{"name":"viscoelastic","params":{"g1":0.5,"tau1_s":1.0,"hold_s":1.0}}, {"name":"rupture","params":{"threshold_n":0.2,"residual_fraction":0.5}}],
 "grav": [{"name":"gravity"}], "grav_rupt_ss": [{"name":"gravity"}, {"name":"rupture","params":{"threshold_n":math.inf,"strain_threshold":0.2,"residual_fraction":0.6}}],
 "ld_grav": [{"name":"large_deformation"}, {"name":"indentor_edge"}, {"name":"gravity"}],
 "slip": [{"name":"interface_slip"}], "ni": [{"name":"near_incompressible"}],
 "found": [{"name":"support_condition","params":{"mode":"foundation","stiffness":1e-3}}],
 "bond": [{"name":"contact_friction","params":{"law":"bonded"}}],
}


def run(out_path: str, refinement: float) -> None:
    out = {}
    for geom in ("cube", "hemisphere"):
        for name, eff in CASES.items():
            try:
                r = simulate(PhantomParams(geometry=geom), ModelConfig(mesh_refinement=refinement, effects=eff))
                out[f"{geom}:{name}"] = {"steps": [[s.target_motion_mm, s.force_n, *s.target_displacement_mm, s.penetration_mm,
                                                    s.contact_nodes, s.time_s or 0.0] for s in r.steps],
                                         "outputs": r.effect_outputs, "its": list(r.contact_iterations)}
            except Exception as e:  # noqa: BLE001 - a failed run is a result to compare too
                out[f"{geom}:{name}"] = {"error": f"{type(e).__name__}: {e}"}
    with open(out_path, "w") as f:
        json.dump(out, f, default=float)


def diff(before: str, after: str) -> None:
    with open(before) as f:
        a = json.load(f)
    with open(after) as f:
        b = json.load(f)
    for k in a:
        x, y = a[k], b.get(k, {"error": "missing"})
        if "error" in x or "error" in y:
            same = x.get("error") == y.get("error")
            print(f"{k:28s} failed {'with the same message' if same else 'DIFFERENTLY'}: {x.get('error', 'ok')[:100]}")
            continue
        sa, sb = np.array(x["steps"]), np.array(y["steps"])
        rel = float(np.max(np.abs(sa - sb) / np.maximum(np.abs(sa), 1e-12))) if sa.shape == sb.shape else math.inf
        worst = 0.0
        for key in x["outputs"]:
            if key in y["outputs"]:
                va = np.atleast_1d(np.array(x["outputs"][key], dtype=float))
                vb = np.atleast_1d(np.array(y["outputs"][key], dtype=float))
                if va.shape != vb.shape:
                    worst = math.inf
                elif va.size:
                    worst = max(worst, float(np.max(np.abs(va - vb) / np.maximum(np.abs(va), 1e-12))))
        keys = sorted(set(x["outputs"]) ^ set(y["outputs"]))
        print(f"{k:28s} steps {rel:.2e}  outputs {worst:.2e}  keys only on one side {keys}  iterations "
              f"{'same' if x['its'] == y['its'] else 'DIFFER'}  key order {'same' if list(x['outputs']) == list(y['outputs']) else 'differs'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("out")
    r.add_argument("--refinement", type=float, default=0.5)
    d = sub.add_parser("diff")
    d.add_argument("before")
    d.add_argument("after")
    args = ap.parse_args()
    if args.command == "run":
        run(args.out, args.refinement)
    else:
        diff(args.before, args.after)


if __name__ == "__main__":
    main()
