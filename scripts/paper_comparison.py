"""Our FE numbers beside the paper's: the three cases at 2, 4, 6 mm and the one-at-a-time changes of Fig. 9.

    .venv/bin/python scripts/paper_comparison.py [--out runs/reports/paper_comparison] [--refinement 1.0]

Writes ``cases.csv`` (case, indentation, target motion, force), ``one_at_a_time.csv`` (parameter, low and
high value, motion at each, our change in percent, the paper's) and ``paper_comparison.md`` (both tables,
with the qualitative checks of section V), all from the runs made by this script.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import pandas as pd

from fem.cases import CASE_LABELS, paper_cases
from fem.io import atomic_write_text
from fem.model import simulate
from fem.params import ModelConfig, PhantomParams

PAPER_OAT = {
    # parameter: (from, to, the paper's change of target motion at 6 mm, in percent; None: "small")
    "skin_modulus_mpa": (0.5, 5.0, 239.0),
    "skin_thickness_mm": (1.0, 2.0, 54.0),
    "target_depth_mm": (25.0, 15.0, 131.0),
    "target_modulus_mpa": (0.05, 5.0, None),
    "target_diameter_mm": (6.0, 10.0, None),
    "offset_mm": (0.0, 5.0, None),
}
DEPTHS_MM = (2.0, 4.0, 6.0)


def main(out: Path, refinement: float = 1.0) -> dict[str, pd.DataFrame]:
    config = ModelConfig(mesh_refinement=refinement)
    rows = []
    results = {name: simulate(p, config) for name, p in paper_cases().items()}
    for name, r in results.items():
        for d in DEPTHS_MM:  # 2 and 4 mm fall between the 0.3 mm load steps: linear between them
            rows.append(
                {
                    "case": CASE_LABELS[name],
                    "indentation_mm": d,
                    "target_motion_mm": r.value_at(d),
                    "force_n": r.value_at(d, "force_n"),
                    "contact_area_mm2": r.value_at(d, "contact_area_mm2"),
                }
            )
    cases = pd.DataFrame(rows)
    oat = []
    base = PhantomParams()
    for field, (low, high, paper) in PAPER_OAT.items():
        m_low = simulate(base.replaced(**{field: low}), config).target_motion_mm
        m_high = simulate(base.replaced(**{field: high}), config).target_motion_mm
        oat.append(
            {
                "parameter": field,
                "from": low,
                "to": high,
                "motion_from_mm": m_low,
                "motion_to_mm": m_high,
                "ours_change_pct": 100.0 * (m_high / m_low - 1.0),
                "paper_change_pct": paper,
                "paper_says": "small" if paper is None else f"+{paper:g} %",
            }
        )
    oat = pd.DataFrame(oat)
    at6 = {name: r.target_motion_mm for name, r in results.items()}
    checks = {
        "partial support moves the target more than full support": at6["cube_partial"] > at6["cube_full"],
        "the hemisphere moves less than the cube": at6["hemisphere"] < at6["cube_full"],
        "target motion grows with indentation in every case": all(
            all(b.target_motion_mm > a.target_motion_mm for a, b in zip(r.steps, r.steps[1:])) for r in results.values()
        ),
        "skin modulus, skin thickness and shallower depth increase motion (same sign as the paper)": bool(
            (oat.set_index("parameter").loc[["skin_modulus_mpa", "skin_thickness_mm", "target_depth_mm"], "ours_change_pct"] > 0).all()
        ),
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "cases.csv", cases.to_csv(index=False))
    atomic_write_text(out / "one_at_a_time.csv", oat.to_csv(index=False))
    md = [
        "# FE target motion beside the paper's results",
        "",
        f"Made by `scripts/paper_comparison.py --refinement {refinement:g}` (production mesh at 1.0); "
        "P2 tetrahedra, Coulomb friction 0.1, 20 load steps to 6 mm.",
        "",
        "## The paper's three cases",
        "",
        "At 6 mm the motion splits into u (lateral) and v (along the indentor): "
        + "; ".join(f"{CASE_LABELS[n]}: u {r.final.target_displacement_mm[0]:.4f}, v {r.final.target_displacement_mm[1]:.4f} mm" for n, r in results.items())
        + ".",
        "",
        cases.to_markdown(index=False, floatfmt=".4f"),
        "",
        "The paper measured about 0.5-0.6 mm in the cube at 6 mm (6-7 pixels of 0.09 mm) and reports less",
        "motion in the hemisphere, with a fall from 4 to 6 mm that it attributes to rupture (not in this model).",
        "",
        "## One at a time around the baseline (cube, full support, 6 mm; the paper's Fig. 9)",
        "",
        oat.drop(columns=["paper_change_pct"]).to_markdown(index=False, floatfmt=".3f"),
        "",
        "## Qualitative results of the paper (section V)",
        "",
        *[f"- {'holds' if ok else 'FAILS'}: {text}" for text, ok in checks.items()],
        "",
    ]
    atomic_write_text(out / "paper_comparison.md", "\n".join(md))
    return {"cases": cases, "one_at_a_time": oat, "checks": checks}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/reports/paper_comparison"))
    ap.add_argument("--refinement", type=float, default=1.0)
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    res = main(a.out, a.refinement)
    print((a.out / "paper_comparison.md").read_text())
