"""Elastography against known truth: synthetic strain images of three phantoms (ratios 5, 17.6, 50; 5 % noise).

For each: the fitted skin/target ratios and geometry beside the truth (and the free-form map's values), and
the paper's Fig. 6 for the 17.6 phantom; then the numbers the README and the notes quote beside them:
additive noise at contrast 50 over two seeds, the paper's update as printed (undamped) on the 17.6 image,
RF displacement and strain against the known field, and DIC with both template schemes. Writes
``runs/reports/elastography/verification.{md,json}`` and ``fig6.png``.

    python scripts/verify_elastography.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from elastography.forward import Phantom2D, simulate_strain_image, solve_forward
from elastography.images import FrameStack
from elastography.inverse import InverseConfig, reconstruct
from elastography.pipeline import run_elastography, save_figure
from elastography.rf import estimate_displacement, simulate_rf, strain_image_from_rf
from elastography.tracking import TrackingConfig, simulate_bmode, track_target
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
                     "fitted": v, "sd": sd, "from_map": result.segmentation.initial, "truth": truth})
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
    lines += ["", "Fitted value (error against the truth). Read off the free-form modulus map instead: target ratio "
              + ", ".join(f"{r['from_map']['target_modulus_ratio']:.2f} (truth {r['ratio']:g})" for r in rows)
              + f"; iterations {', '.join(str(r['iterations']) for r in rows)}."]
    extra = others()
    lines += ["", "## Beside it", ""] + [f"- {k}: {v}" for k, v in extra.items()]
    lines += ["", "`python scripts/verify_elastography.py`."]
    atomic_write_text(OUT / "verification.md", "\n".join(lines) + "\n")
    atomic_write_text(OUT / "verification.json", dumps_json({"phantoms": rows, "other": extra}, indent=1) + "\n")
    print("\n".join(lines))


def others() -> dict[str, str]:
    out = {}
    ph = Phantom2D(skin_modulus_ratio=50.0, target_modulus_ratio=50.0)
    skin = [run_elastography(simulate_strain_image(ph, noise=0.05, noise_kind="additive", seed=s)).segmentation.values
            ["skin_modulus_ratio"] for s in (0, 7)]
    out["additive noise (5 % of the gel's strain), contrast 50, seeds 0 and 7: skin ratio"] = \
        ", ".join(f"{v:.1f} ({100 * (v / 50 - 1):+.0f} %)" for v in skin)
    for ratio in (17.6, 50.0):
        ph = Phantom2D(skin_modulus_ratio=ratio, target_modulus_ratio=ratio)
        image = simulate_strain_image(ph, noise=0.05, seed=0)
        for label, cfg in (("as printed (relaxation 1, no smoothing)", InverseConfig(relaxation=1.0, smoothing_mm=0.0)),
                           ("as printed, tolerance 1 %", InverseConfig(relaxation=1.0, smoothing_mm=0.0, tolerance=0.01)),
                           ("damped (the default)", InverseConfig()),
                           ("damped, tolerance 1 %", InverseConfig(tolerance=0.01))):
            m = reconstruct(image, cfg, strict=False)
            z, x = m.axes_mm()
            Z, X = np.meshgrid(z, x, indexing="ij")
            out[f"the paper's update {label}, contrast {ratio:g}"] = (
                f"{'converged' if m.converged else 'not converged'} after {m.iterations} iterations (last RMS change "
                f"{m.history[-1]['rms_change']:.3f}); map: skin {np.median(m.modulus[Z < 1.2]):.2f}, target "
                f"{np.median(m.modulus[(Z - 20) ** 2 + X ** 2 < 2.4 ** 2]):.2f}, range {m.modulus.min():.3g}-{m.modulus.max():.3g}")
    sol = solve_forward(Phantom2D(compression_mm=0.4, mesh_size_mm=1.0))

    def field(z, x):  # noqa: ANN001, ANN202
        s = sol.sample(z, x)
        return s["u_axial_mm"], s["u_lateral_mm"]

    frames = simulate_rf(field, seed=1)
    disp = estimate_displacement(frames)
    Z, X = np.meshgrid(disp.depth_mm, disp.lateral_mm, indexing="ij")
    truth = sol.sample(Z, X)
    uniform = (Z > 4) & (Z < 12)
    rms = 1e3 * np.sqrt(np.mean((disp.displacement_mm - truth["u_axial_mm"])[uniform] ** 2))
    strain = strain_image_from_rf(frames).strain
    out["RF (7.5 MHz, 39 MHz sampling), uniform gel"] = (
        f"displacement error {rms:.2f} um RMS; mean strain {np.mean(strain[uniform]):.5f} vs {np.mean(truth['strain'][uniform]):.5f}; "
        f"median pixel strain error {100 * np.median(np.abs(strain[uniform] / truth['strain'][uniform] - 1)):.1f} %")
    px, ramp = 0.09, np.clip(np.arange(128) / 32 / 3.0, 0, 1)
    shift = np.column_stack([0.21 * ramp, 0.55 * ramp])
    for seed in (3, 4):
        stack = FrameStack(simulate_bmode(shift / px, seed=seed), (px, px), 1 / 32)
        errs = []
        for ref in ("first", "previous"):
            track = track_target(stack, TrackingConfig(reference=ref), centre_mm=(80 * px, 80 * px), radius_mm=40 * px)
            errs.append(f"{ref} {np.abs(track.mean_mm - shift[::2]).max():.4f} mm")
        out[f"DIC, speckle moved 0.59 mm over 4 s, seed {seed}: largest error"] = ", ".join(errs)
    return out


if __name__ == "__main__":
    main()
