"""Elastography against known truth: synthetic strain images of three phantoms (ratios 5, 17.6, 50; 5 % noise).

For each: the fitted skin/target ratios and geometry beside the truth, and the paper's Fig. 6 for the
17.6 phantom. Writes ``runs/reports/elastography/verification.{md,json}`` and ``fig6.png``.

    python scripts/verify_elastography.py
"""

from __future__ import annotations

from pathlib import Path

from elastography.forward import Phantom2D, simulate_strain_image
from elastography.pipeline import run_elastography, save_figure
from fem.io import atomic_write_text, dumps_json

OUT = Path("runs/reports/elastography")
PHANTOMS = {  # ratio: (target depth, diameter, lateral position, skin thickness), as in tests/test_elastography.py
    5.0: (18.0, 7.0, 1.5, 1.2),
    17.6: (20.0, 8.0, 0.0, 1.5),
    50.0: (21.0, 9.0, -2.0, 1.8),
}


def main() -> None:
    rows = []
    for ratio, (depth, diameter, x, skin) in PHANTOMS.items():
        ph = Phantom2D(skin_modulus_ratio=ratio, target_modulus_ratio=ratio, target_depth_mm=depth,
                       target_diameter_mm=diameter, target_x_mm=x, skin_thickness_mm=skin)
        result = run_elastography(simulate_strain_image(ph, noise=0.05, seed=int(ratio)))
        v, sd = result.segmentation.values, result.segmentation.sd
        truth = {"skin_modulus_ratio": ratio, "target_modulus_ratio": ratio, "skin_thickness_mm": skin,
                 "target_depth_mm": depth, "target_diameter_mm": diameter, "target_x_mm": x}
        rows.append({"ratio": ratio, "iterations": result.modulus_map.iterations, "seconds": result.modulus_map.seconds,
                     "fitted": v, "sd": sd, "truth": truth})
        if ratio == 17.6:
            save_figure(result, OUT / "fig6.png")
    lines = ["# Elastography on synthetic strain images (5 % noise)", "",
             "| ratio | skin ratio | target ratio | skin thickness (mm) | target depth (mm) | diameter (mm) | lateral (mm) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        f, t = r["fitted"], r["truth"]
        rel = lambda k: f"{f[k]:.2f} ({100 * (f[k] / t[k] - 1):+.1f} %)"  # noqa: E731
        ab = lambda k: f"{f[k]:.2f} ({f[k] - t[k]:+.2f})"  # noqa: E731
        lines.append(f"| {r['ratio']:g} | {rel('skin_modulus_ratio')} | {rel('target_modulus_ratio')} | "
                     f"{ab('skin_thickness_mm')} | {ab('target_depth_mm')} | {ab('target_diameter_mm')} | {ab('target_x_mm')} |")
    lines += ["", "Fitted value (error against the truth). `python scripts/verify_elastography.py`."]
    atomic_write_text(OUT / "verification.md", "\n".join(lines) + "\n")
    atomic_write_text(OUT / "verification.json", dumps_json(rows, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
