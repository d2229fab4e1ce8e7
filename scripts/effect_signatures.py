"""The signature of each physical effect: target motion and force at 2, 4 and 6 mm with the effect on at a
representative value, beside the baseline, for the cube (full support) and the hemisphere; and each effect's
cost as a ratio to a linear run of the baseline on the same mesh just before it (the machine's load drifts over
the half hour this takes), timed in this process.

    .venv/bin/python scripts/effect_signatures.py [--refinement 1.0] [--out runs/reports/effects]

Writes ``signatures.csv`` (one row per case, effect and depth; ``params``: each effect's settings by its name), ``signatures.md`` (the table) and
``cost.json``. Production mesh by default; run it on an idle machine (the cost ratios are timings).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import pandas as pd

from fem.errors import FEError
from fem.io import atomic_write_text
from fem.model import simulate
from fem.params import ModelConfig, PhantomParams

DEPTHS_MM = (2.0, 4.0, 6.0)
REPRESENTATIVE = {
    "large_deformation": {},
    "near_incompressible": {"poisson_ratio": 0.495},
    "contact_friction": {"law": "bonded"},
    "support_condition": {"mode": "foundation", "stiffness": 1e-3},
    "rupture": {"threshold_n": 0.3, "residual_fraction": 0.5},
    "viscoelastic": {"g1": 0.5, "tau1_s": 1.0, "speed_mm_s": 2.0, "hold_s": 0.0},
    "interface_slip": {"shear_stiffness": 1e-5},
    "gravity": {"density_kg_m3": 1000.0},
    "indentor_edge": {"edge_radius_mm": 0.25},
}
"""One value per effect, chosen inside its bounds and away from its baseline."""
SKIN_STRAIN_RUPTURE = {"threshold_n": math.inf, "strain_threshold": 0.3, "residual_fraction": 0.5}
"""The rupture at the skin's largest principal element strain of 0.3 alone (the force threshold off)."""
COMBINED = {
    "large_deformation + indentor_edge": (("large_deformation", None), ("indentor_edge", None)),
    "blunt tip": (("indentor_edge", {"edge_radius_mm": 1.0}),),
    "large_deformation + blunt tip": (("large_deformation", None), ("indentor_edge", {"edge_radius_mm": 1.0})),
    "large_deformation + rupture": (("large_deformation", None), ("rupture", None)),
    "rupture at a skin strain": (("rupture", SKIN_STRAIN_RUPTURE),),
    "large_deformation + rupture at a skin strain": (("large_deformation", None), ("rupture", SKIN_STRAIN_RUPTURE)),
}
"""Effects together, each at its representative value unless given: the large deformation meets a rounded rim
(a sharp one is a strain singularity), and a blunt tip, the rim rounded with the indentor's own radius (the
paper's 2-mm indentor: a hemispherical end), alone (the linear model: what the tip's shape does) and with the
large deformation; and the large deformation with the skin's rupture (the paper's hemisphere, where the skin
probably ruptured between 4 and 6 mm), the rupture also at a skin strain instead of a force (``SKIN_STRAIN_RUPTURE``)."""
CASES = {"cube, full support": PhantomParams(), "hemisphere": PhantomParams(geometry="hemisphere")}


def _effects(label: str) -> list[dict]:
    parts = COMBINED.get(label, ((label, None),))
    return [{"name": name, "params": REPRESENTATIVE[name] if params is None else params} for name, params in parts]


def _params_json(effects: list[dict] | None) -> str:
    """Each effect's settings by its name, infinity written ``"inf"`` (as ``--effect k=inf`` takes it)."""
    return json.dumps({e["name"]: {k: "inf" if v == math.inf else v for k, v in e["params"].items()} for e in effects or ()})


def _value(label: str) -> str:
    if label == "baseline":
        return "—"
    parts = [", ".join(f"{k}={v}" for k, v in e["params"].items()) or "on" for e in _effects(label)]
    return " + ".join(parts)


def main(refinement: float = 1.0, out: Path = Path("runs/reports/effects")) -> pd.DataFrame:
    rows, cost, failures, intrusions, ruptures = [], {}, {}, {}, {}
    simulate(PhantomParams(), ModelConfig(mesh_refinement=refinement))  # warm-up: imports, gmsh, MKL (not timed)
    for case, params in CASES.items():
        runs = {"baseline": None, **{label: _effects(label) for label in (*REPRESENTATIVE, *COMBINED)}}
        for label, effects in runs.items():
            config = ModelConfig(mesh_refinement=refinement, effects=effects or ())
            base_wall = simulate(params, config.replaced(effects=())).wall_s  # the pair's linear run
            tic = time.perf_counter()
            try:
                r = simulate(params, config)
            except FEError as exc:  # reported in the table, not hidden; the depths it reached are shown
                wall = time.perf_counter() - tic
                cost.setdefault(case, {})[label] = {"wall_s": wall, "linear_s": base_wall, "ratio_to_linear": wall / base_wall,
                                                    "failed": str(exc)}
                failures[(case, label)] = str(exc)
                print(f"{case:<20} {label:<20} FAILED after {wall:.1f} s: {exc}", flush=True)
                partial = getattr(exc, "partial", None)
                if partial is None or not partial.steps:
                    continue
                r = partial
                cost[case][label]["reached_mm"] = r.steps[-1].indentation_mm
            if (case, label) not in failures:
                wall = r.wall_s
                cost.setdefault(case, {})[label] = {"wall_s": wall, "linear_s": base_wall, "ratio_to_linear": wall / base_wall}
            if "rupture_indentation_mm" in r.effect_outputs or "skin_strain" in r.effect_outputs:
                ruptures[(case, label)] = r.effect_outputs
            depths = [s.indentation_mm for s in r.steps]
            inside = [(d, v) for d, v in zip(depths, r.effect_outputs.get("rim_intrusion_mm", ())) if v > 0]
            if inside:
                intrusions[(case, label)] = (len(inside), len(depths), inside[0][0], max(inside, key=lambda dv: dv[1]))
            for d in DEPTHS_MM:
                rows.append({
                    "case": case, "effect": label, "params": _params_json(runs[label]), "indentation_mm": d,
                    "target_motion_mm": r.value_at(d), "force_n": r.value_at(d, "force_n"),
                })
            print(f"{case:<20} {label:<20} {r.target_motion_mm:8.4f} mm {r.force_n:8.4f} N  {wall:7.2f} s "
                  f"({wall / base_wall:5.2f}x linear)", flush=True)
    table = pd.DataFrame(rows)
    base = table[table.effect == "baseline"].set_index(["case", "indentation_mm"])
    for q in ("target_motion_mm", "force_n"):
        table[f"{q}_change_pct"] = [
            100.0 * (v / base.loc[(c, d), q] - 1.0) if base.loc[(c, d), q] else math.nan
            for c, d, v in zip(table.case, table.indentation_mm, table[q])
        ]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "signatures.csv", table.to_csv(index=False))
    lines = ["# Effect signatures", "",
             f"`python scripts/effect_signatures.py --refinement {refinement:g}`; each effect on at the value shown, "
             "target motion (mm) and force (N) at each indentation, with the change from the baseline; cost: the run's time "
             "over a linear baseline run just before it.", ""]
    for case in CASES:
        lines += [f"## {case}", "", "| effect | value | " + " | ".join(f"U at {d:g} mm" for d in DEPTHS_MM) + " | "
                  + " | ".join(f"F at {d:g} mm" for d in DEPTHS_MM) + " | cost x linear |",
                  "|---|---|" + "---|" * (2 * len(DEPTHS_MM) + 1)]
        notes = []
        for label in runs:
            value = _value(label)
            sub = table[(table.case == case) & (table.effect == label)].set_index("indentation_mm")
            if sub.empty:
                lines.append(f"| {label} | {value} | failed (note {len(notes) + 1})" + " |" * (2 * len(DEPTHS_MM) + 1))
                notes.append(f"{label}: {failures[(case, label)]}")
                continue
            cells = [_cell(sub, d, "target_motion_mm") for d in DEPTHS_MM] + [_cell(sub, d, "force_n") for d in DEPTHS_MM]
            ratio = f"{cost[case][label]['ratio_to_linear']:.2f}"
            if (case, label) in failures:
                cells = [c if c else f"failed (note {len(notes) + 1})" for c in cells]
                notes.append(f"{label}: converged to {cost[case][label]['reached_mm']:g} mm, then {failures[(case, label)]}")
                ratio += f" (to {cost[case][label]['reached_mm']:g} mm)"
            if (case, label) in ruptures:
                ratio += f" (note {len(notes) + 1})"
                at = ruptures[(case, label)]
                strain = f", skin strain {at['rupture_skin_strain']:.3f}" if "rupture_skin_strain" in at else ""
                notes.append(f"{label}: the skin ruptures at {at['rupture_indentation_mm']:.3f} mm (`rupture_indentation_mm`; "
                             f"force {at['rupture_force_n']:.3f} N{strain})" if "rupture_indentation_mm" in at else
                             f"{label}: no rupture; the skin's largest principal element strain reaches "
                             f"{max(at['skin_strain']):.3f} (`skin_strain`)")
            if (case, label) in intrusions:
                k, n, d0, (d1, v1) = intrusions[(case, label)]
                ratio += f" (note {len(notes) + 1})"
                notes.append(f"{label}: surface nodes outside the contact zone lie inside the indentor (skin drawn in "
                             f"under the face from beside the rim, or nodes of facets that straddle the rim, which the "
                             f"zone leaves out; the side wall is not modelled) at {k} of {n} load steps, the first at "
                             f"{d0:g} mm, the deepest {v1:.3f} mm at {d1:g} mm: `rim_intrusion_mm`")
            lines.append(f"| {label} | {value} | " + " | ".join(cells) + f" | {ratio} |")
        lines += [""] + [f"{i}. {n}".replace("|", "/") for i, n in enumerate(notes, 1)] + ([""] if notes else [])
    atomic_write_text(out / "signatures.md", "\n".join(lines))
    atomic_write_text(out / "cost.json", json.dumps({"refinement": refinement, "cost": cost}, indent=2))
    return table


def _cell(sub: pd.DataFrame, depth: float, quantity: str) -> str:
    value = sub.loc[depth, quantity]
    return "" if not math.isfinite(value) else f"{value:.3f} ({sub.loc[depth, quantity + '_change_pct']:+.1f} %)"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refinement", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=Path("runs/reports/effects"))
    a = ap.parse_args()
    main(a.refinement, a.out)
