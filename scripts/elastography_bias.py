"""Elastography against two independent truths over Table I: bias, its causes, and the intervals' coverage.

Twenty phantoms from a scrambled Sobol design over the elastography's part of Table I (skin 1-2 mm,
skin and target 3-50 x the gel, targets 6-10 mm across at 14-25 mm depth, within 4 mm of the centre;
targets end 2.5 mm above the 30 mm image's bottom). Each is imaged by both forward discretisations of
``elastography.forward`` (quadratic triangles ``P2`` and biquadratic quadrilaterals ``Q2``): noise-free,
and with 2, 3.5 and 5 % relative noise (seeds 0, 1, 2). Reported: every fitted parameter's error, the
share of errors inside the reported 1-sd and 2-sd intervals per parameter and truth, and the model error
that ``elastography.segment.MODEL_ERROR`` holds, calibrated on the P2 truth's noisy fits (``calibrate``), with
its coverage on 10 phantoms the calibration did not see. Cached fits carry no code version: after a change
to the inverse model, delete ``bias_runs.json``.

``--agreement`` checks the two truths against each other and their own refinement (mesh 0.8 and 0.4 mm);
``--ablation`` undoes one choice of the inverse model at a time on the first 8 phantoms (P2, noise-free)
to show which one removed which bias. Fits are kept in ``runs/reports/elastography/bias_runs.json``, so an
interrupted run resumes. Writes ``runs/reports/elastography/bias.{md,json}``.

    python scripts/elastography_bias.py [--agreement] [--ablation] [--only-noise-free]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from unittest.mock import patch

import numpy as np
from scipy.stats import qmc

from elastography import segment
from elastography.forward import Phantom2D, simulate_strain_image, solve_forward
from elastography.inverse import InverseConfig, StrainProblem
from elastography.pipeline import run_elastography
from elastography.segment import MODEL_ERROR, PARAMETERS, combine_sd
from fem.io import atomic_write_text, dumps_json

OUT = Path("runs/reports/elastography")
RUNS = OUT / "bias_runs.json"
NOISE = {0: 0.02, 1: 0.035, 2: 0.05}
"""Relative noise per seed."""
ABLATED = 8
HELD_OUT, HELD_OUT_SEED = 10, 33
"""Phantoms of the out-of-sample coverage check and their design's scramble seed."""
RATIOS = ("skin_modulus_ratio", "target_modulus_ratio")


def design(n: int = 20, seed: int = 32) -> list[dict[str, float]]:
    """The phantoms: Sobol points in order, skipping those whose target leaves the image or meets the skin."""
    out = []
    for u in qmc.Sobol(6, scramble=True, seed=seed).random(64):
        skin = 1.0 + u[0]
        ratio = [float(np.exp(np.log(3.0) + v * np.log(50.0 / 3.0))) for v in u[1:3]]
        diameter, depth, x = 6.0 + 4.0 * u[3], 14.0 + 11.0 * u[4], -4.0 + 8.0 * u[5]
        if depth + diameter / 2 > 27.5 or depth - diameter / 2 < skin + 3.0:
            continue
        out.append({"skin_thickness_mm": round(float(skin), 3), "skin_modulus_ratio": round(ratio[0], 3),
                    "target_modulus_ratio": round(ratio[1], 3), "target_diameter_mm": round(float(diameter), 3),
                    "target_depth_mm": round(float(depth), 3), "target_x_mm": round(float(x), 3)})
        if len(out) == n:
            return out
    raise RuntimeError("the design ran out of Sobol points")


def error(parameter: str, fitted: float, truth: float) -> float:
    """mm for the lengths, relative for the ratios."""
    return fitted / truth - 1.0 if parameter in RATIOS else fitted - truth


class Store:
    """Fits by key, rewritten atomically after each one (an interrupted run resumes)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.rows = json.loads(path.read_text()) if path.exists() else {}

    def get(self, key: str, compute):  # noqa: ANN001, ANN201
        if key not in self.rows:
            self.rows[key] = compute()
            atomic_write_text(self.path, dumps_json(self.rows, indent=0) + "\n")
        return self.rows[key]


def fit_record(image, config: InverseConfig | None = None) -> dict:  # noqa: ANN001
    t0 = time.perf_counter()
    r = run_elastography(image, config=config)
    s = r.segmentation
    return {"values": s.values, "sd_statistical": s.sd_statistical, "residual_rms": s.residual_rms,
            "seconds": time.perf_counter() - t0}


def main_runs(store: Store, phantoms: list[dict[str, float]], noisy: bool, elements: tuple[str, ...] = ("P2", "Q2"),
              prefix: str = "") -> None:
    """Fit every phantom's images from each truth; keys ``{prefix}{element}/{i}/clean`` and ``.../seed{s}``."""
    for element in elements:
        for i, p in enumerate(phantoms):
            key = f"{prefix}{element}/{i}"
            keys = [f"{key}/clean"] + ([f"{key}/seed{s}" for s in NOISE] if noisy else [])
            if all(k in store.rows for k in keys):
                continue
            ph = Phantom2D(element=element, **p)
            sol = solve_forward(ph)
            store.get(keys[0], lambda: fit_record(simulate_strain_image(ph, noise=0.0, solution=sol)))
            for s in NOISE if noisy else ():
                store.get(f"{key}/seed{s}", lambda s=s: fit_record(simulate_strain_image(ph, noise=NOISE[s], seed=s, solution=sol)))
            print(f"{prefix}{element} phantom {i}: done", flush=True)


def calibrate(store: Store, phantoms: list[dict[str, float]]) -> dict[str, float]:
    """The model error per parameter that makes the 1-sd intervals of the P2 truth's noisy fits cover 68 %.

    Fit ``i`` is covered when ``|e_i| <= hypot(sd_stat_i, s)``, that is when ``s >= sqrt(e_i^2 - sd_stat_i^2)``;
    ``s`` is the 68th percentile of those thresholds.
    """
    e = errors(store, phantoms, "P2", "noisy")
    return {p: float(np.percentile(np.sqrt(np.maximum(e[p] ** 2 - e[f"stat:{p}"] ** 2, 0.0)), 68)) for p in PARAMETERS}


def coverage_table(noisy: dict[str, dict[str, np.ndarray]], summary: dict, tag: str, largest: bool) -> list[str]:
    """Per parameter and truth: the share of errors inside the 1-sd and 2-sd intervals (and the largest error)."""
    cols = ("1 sd", "2 sd", "largest") if largest else ("1 sd", "2 sd")
    lines = ["| parameter | " + " | ".join(f"{el} {c}" for el in noisy for c in cols) + " |",
             "| --- |" + " --- |" * (len(cols) * len(noisy))]
    for p in PARAMETERS:
        cells = []
        for el, e in noisy.items():
            z = np.abs(e[p]) / e[f"sd:{p}"]
            cells += [f"{100 * np.mean(z <= 1):.0f} %", f"{100 * np.mean(z <= 2):.0f} %"]
            cells += [fmt(p, e[p][np.argmax(np.abs(e[p]))])] if largest else []
            summary[f"{el}/{tag}/{p}"] = {"errors": e[p].tolist(), "sd": e[f"sd:{p}"].tolist(),
                                          "cover_1sd": float(np.mean(z <= 1)), "cover_2sd": float(np.mean(z <= 2))}
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return lines


def errors(store: Store, phantoms: list[dict[str, float]], element: str, kind: str,
           which: range | None = None) -> dict[str, np.ndarray]:
    """Per parameter: errors, the reported sd (``sd:``, model error from the code's MODEL_ERROR) and the
    statistical one (``stat:``), over the phantoms ``which`` (all by default). Ratios relative."""
    out: dict[str, list] = {p: [] for p in PARAMETERS}
    sds: dict[str, list] = {p: [] for p in PARAMETERS}
    stats: dict[str, list] = {p: [] for p in PARAMETERS}
    for i in which or range(len(phantoms)):
        truth = phantoms[i]
        for key in ([f"{element}/{i}/clean"] if kind == "clean" else [f"{element}/{i}/seed{s}" for s in NOISE]):
            row = store.rows.get(key)
            if row is None:
                continue
            for p in PARAMETERS:
                v = row["values"][p]
                out[p].append(error(p, v, truth[p]))
                sd = combine_sd(p, row["sd_statistical"][p], v)
                sds[p].append(sd / v if p in RATIOS else sd)
                stats[p].append(row["sd_statistical"][p] / (v if p in RATIOS else 1.0))
    return ({p: np.array(out[p]) for p in PARAMETERS} | {f"sd:{p}": np.array(sds[p]) for p in PARAMETERS}
            | {f"stat:{p}": np.array(stats[p]) for p in PARAMETERS})


def noise_z(store: Store, phantoms: list[dict[str, float]], element: str) -> dict[str, float]:
    """Per parameter: the RMS of each noisy fit's departure from the noise-free fit in units of its ``sd_statistical``."""
    z: dict[str, list] = {p: [] for p in PARAMETERS}
    for i in range(len(phantoms)):
        clean = store.rows.get(f"{element}/{i}/clean")
        for s in NOISE:
            row = store.rows.get(f"{element}/{i}/seed{s}")
            if clean is None or row is None:
                continue
            for p in PARAMETERS:
                z[p].append((row["values"][p] - clean["values"][p]) / row["sd_statistical"][p])
    return {p: float(np.sqrt(np.mean(np.square(v)))) for p, v in z.items() if v}


def fmt(p: str, e: float) -> str:
    return f"{100 * e:+.1f} %" if p in RATIOS else f"{e:+.3f}"


def _centre_strains(self, E_grid):  # noqa: ANN001, ANN202
    """The comparison before: the model's element-centre strains, smoothed by [1, 2, 1] / 4 per axis."""
    from scipy import ndimage

    g = self.model_strain_grid(E_grid)
    return ndimage.correlate1d(ndimage.correlate1d(g, [0.25, 0.5, 0.25], axis=0, mode="nearest"),
                               [0.25, 0.5, 0.25], axis=1, mode="nearest")


def _mixing(kind: str):  # noqa: ANN202
    def moduli(skin, target, v):  # noqa: ANN001, ANN202
        gel = np.clip(1.0 - skin - target, 0.0, 1.0)
        rs, rt = v["skin_modulus_ratio"], v["target_modulus_ratio"]
        if kind == "arithmetic":
            return gel + skin * rs + target * rt
        return np.exp(skin * np.log(rs) + target * np.log(rt))
    return moduli


ABLATION = {
    "the inverse model as it is": {},
    "cut elements: arithmetic mean of the moduli": {"moduli": "arithmetic"},
    "cut elements: geometric mean": {"moduli": "geometric"},
    "free sides at the image's edges (tissue_width_mm 0)": {"config": InverseConfig(tissue_width_mm=0.0)},
    "model compared at the element centres, not through the pixels": {"centres": True},
    "images of point samples (pixel_samples 1), not pixel means": {"points": True},
    "the log residual's floor at 1 % of the median strain, not 5 %": {"floor": 0.01},
}


def ablation_runs(store: Store, phantoms: list[dict[str, float]]) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for label, change in ABLATION.items():
        rows = []
        for i, p in enumerate(phantoms[:ABLATED]):
            def compute(p=p, change=change):  # noqa: ANN202
                ph = Phantom2D(**p)
                image = simulate_strain_image(ph, noise=0.0, pixel_samples=1 if change.get("points") else 4)
                with patch.object(segment, "phantom_moduli", _mixing(change["moduli"]) if "moduli" in change else segment.phantom_moduli), \
                        patch.object(segment, "NOISE_FLOOR_REL", change.get("floor", segment.NOISE_FLOOR_REL)), \
                        patch.object(StrainProblem, "imaged_strain_grid", _centre_strains if change.get("centres") else StrainProblem.imaged_strain_grid):
                    return fit_record(image, change.get("config"))
            rows.append((p, store.get(f"ablation/{label}/{i}", compute)))
        out[label] = {q: np.array([error(q, r["values"][q], p[q]) for p, r in rows]) for q in PARAMETERS}
        print(f"ablation: {label}: done", flush=True)
    return out


def agreement() -> list[str]:
    lines = ["## The two truths", "",
             "RMS and median of the relative difference between strain images (noise-free, 150 x 150 pixels):", "",
             "| phantom | P2 0.8 vs P2 0.4 mm | Q2 0.8 vs Q2 0.4 mm | P2 0.4 vs Q2 0.4 mm (converged) | P2 0.8 vs Q2 0.8 mm |",
             "| --- | --- | --- | --- | --- |"]
    for i, p in enumerate(design()[:3]):
        img = {(el, m): simulate_strain_image(Phantom2D(element=el, mesh_size_mm=m, **p), noise=0.0).strain
               for el in ("P2", "Q2") for m in (0.8, 0.4)}

        def diff(a, b):  # noqa: ANN001, ANN202
            d = np.abs(img[a] / img[b] - 1.0)
            return f"{100 * np.sqrt(np.mean(d ** 2)):.2f} % ({100 * np.median(d):.3f} %)"
        lines.append(f"| {i} | {diff(('P2', 0.8), ('P2', 0.4))} | {diff(('Q2', 0.8), ('Q2', 0.4))} | "
                     f"{diff(('P2', 0.4), ('Q2', 0.4))} | {diff(('P2', 0.8), ('Q2', 0.8))} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agreement", action="store_true", help="compare the two truths and their refinements")
    ap.add_argument("--ablation", action="store_true", help="undo one choice of the inverse model at a time")
    ap.add_argument("--only-noise-free", action="store_true", help="skip the noisy images")
    args = ap.parse_args()
    store = Store(RUNS)
    phantoms = design()
    main_runs(store, phantoms, noisy=not args.only_noise_free)
    lines = ["# Elastography bias and coverage over Table I", "",
             f"{len(phantoms)} phantoms (scrambled Sobol, `scripts/elastography_bias.py`), each imaged by both truths.", "",
             "## Noise-free: the largest error and the mean", "",
             "| truth | " + " | ".join(PARAMETERS) + " |", "| --- |" + " --- |" * len(PARAMETERS)]
    summary: dict = {"phantoms": phantoms, "model_error_in_code": MODEL_ERROR}
    for element in ("P2", "Q2"):
        e = errors(store, phantoms, element, "clean")
        lines.append(f"| {element} | " + " | ".join(f"{fmt(p, e[p][np.argmax(np.abs(e[p]))])} (mean {fmt(p, e[p].mean())})"
                                                   for p in PARAMETERS) + " |")
        summary[f"{element}/clean"] = {p: e[p].tolist() for p in PARAMETERS}
    apart = {p: summary["P2/clean"][p] for p in PARAMETERS}
    apart = {p: float(np.max(np.abs(np.subtract(summary["Q2/clean"][p], apart[p])))) for p in PARAMETERS}
    lines += ["", "The two truths' fits differ by at most " + ", ".join(
        f"{p} {100 * v:.2f} %" if p in RATIOS else f"{p} {v:.4f}" for p, v in apart.items())
              + ": the error is the inverse model's, not a discretisation's."]
    calibrated = calibrate(store, phantoms) if not args.only_noise_free else {}
    summary["model_error_calibrated"] = calibrated
    lines += ["", "Lengths in mm, ratios relative."]
    noisy = {el: errors(store, phantoms, el, "noisy") for el in ("P2", "Q2")}
    if noisy["P2"]["skin_thickness_mm"].size:
        lines += ["", "## With noise: coverage of the reported intervals", "",
                  "The model error (`MODEL_ERROR` in elastography/segment.py) is calibrated on the P2 truth's noisy fits: "
                  "per parameter the smallest that makes 68 % of their 1-sd intervals cover the error ("
                  + ", ".join(f"{p} {fmt(p, v)[1:]}" for p, v in calibrated.items()) + "; the code holds "
                  + ", ".join(f"{fmt(p, v)[1:]}" for p, v in MODEL_ERROR.items()) + ").", "",
                  "2, 3.5 and 5 % relative noise (seeds 0, 1, 2); the share of the errors inside the reported 1-sd and 2-sd "
                  "intervals (goal 60-75 % and at least 90 %), and the largest error.", ""]
        lines += coverage_table(noisy, summary, "noisy", largest=True)
        held = design(HELD_OUT, seed=HELD_OUT_SEED)
        main_runs(store, held, noisy=True, elements=("P2",), prefix="held/")
        lines += ["", f"Out of sample: {HELD_OUT} other phantoms (the same design with another scramble), P2 truth, the same "
                  "noise; the model error as in the code.", ""]
        lines += coverage_table({"P2": errors(store, held, "held/P2", "noisy")}, summary, "held_out", largest=True)
        summary["held_out_phantoms"] = held
        lines += ["", "The noise alone against its sd: the RMS over fits of (noisy fit - noise-free fit) / `sd_statistical` "
                  "(1 if the statistical sd is exact, below 1 if conservative):", "",
                  "| truth | " + " | ".join(PARAMETERS) + " |", "| --- |" + " --- |" * len(PARAMETERS)]
        for el in ("P2", "Q2"):
            z = noise_z(store, phantoms, el)
            lines.append(f"| {el} | " + " | ".join(f"{z[p]:.2f}" for p in PARAMETERS) + " |")
            summary[f"{el}/noise_z_rms"] = z
        n = noisy["P2"]["skin_thickness_mm"].size + noisy["Q2"]["skin_thickness_mm"].size
        secs = [r["seconds"] for r in store.rows.values() if "seconds" in r]
        lines += ["", f"{n} noisy fits; image -> estimate {np.median(secs):.1f} s median."]
    if args.ablation:
        abl = ablation_runs(store, phantoms)
        lines += ["", "## Which choice removed which bias", "",
                  f"One choice undone at a time, the first {ABLATED} phantoms, P2 truth, noise-free: the mean error (the largest).", "",
                  "| change | " + " | ".join(PARAMETERS) + " |", "| --- |" + " --- |" * len(PARAMETERS)]
        for label, e in abl.items():
            lines.append(f"| {label} | " + " | ".join(f"{fmt(p, e[p].mean())} ({fmt(p, e[p][np.argmax(np.abs(e[p]))])})"
                                                      for p in PARAMETERS) + " |")
            summary[f"ablation/{label}"] = {p: e[p].tolist() for p in PARAMETERS}
    if args.agreement:
        lines += [""] + agreement()
    lines += ["", "`python scripts/elastography_bias.py --agreement --ablation`."]
    atomic_write_text(OUT / "bias.md", "\n".join(lines) + "\n")
    atomic_write_text(OUT / "bias.json", dumps_json(summary, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
