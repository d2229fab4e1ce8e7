"""Strain image -> modulus map -> segmentation -> ``PhantomEstimate``, in one call, with the paper's Fig. 6.

>>> setup = CompressionSetup(gel_modulus_kpa=10.0, indentor_x_mm=0.0)
>>> setup.geometry
'cube'
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from elastography.images import StrainImage
from elastography.inverse import InverseConfig, ModulusMap, StrainProblem, reconstruct
from elastography.segment import Segmentation, fit_geometry
from fem.params import GEOMETRIES, SUPPORTS, Record
from fem.validation import check_choice, check_number
from planner.estimate import PhantomEstimate


@dataclass(frozen=True)
class CompressionSetup(Record):
    """What the strain image alone cannot say: the material model, the gel's modulus, where the needle goes."""

    record_schema: ClassVar[int] = 1

    poisson_ratio: float = 0.3
    """Of the plane-stress inverse model (the paper's FE value)."""
    gel_modulus_kpa: float = 10.0
    """Absolute modulus of the gel; elastography measures only ratios to it."""
    indentor_x_mm: float = 0.0
    """Lateral position of the planned insertion axis in the image's lateral coordinate (with the default
    origin, 0 is the image's middle); the planner's ``offset_mm`` is the target's position relative to it."""
    geometry: str = "cube"
    support: str = "full"

    def __post_init__(self) -> None:
        name = "CompressionSetup"
        check_number(name, "poisson_ratio", self.poisson_ratio, 0.0, 0.5, high_open=True)
        check_number(name, "gel_modulus_kpa", self.gel_modulus_kpa, 1e-3, 1e4)
        check_number(name, "indentor_x_mm", self.indentor_x_mm, -100.0, 100.0)
        check_choice(name, "geometry", self.geometry, GEOMETRIES)
        check_choice(name, "support", self.support, SUPPORTS)


@dataclass(frozen=True)
class ElastographyResult:
    image: StrainImage
    modulus_map: ModulusMap
    segmentation: Segmentation
    estimate: PhantomEstimate
    setup: CompressionSetup
    config: InverseConfig

    def to_dict(self) -> dict[str, Any]:
        m, s = self.modulus_map, self.segmentation
        return {
            "estimate": self.estimate.to_dict(),
            "segmentation": {"values": s.values, "sd": s.sd, "sd_statistical": s.sd_statistical, "from_map": s.initial,
                             "residual_rms": s.residual_rms, "fit_evaluations": s.evaluations},
            "reconstruction": {"iterations": m.iterations, "converged": m.converged, "seconds": m.seconds,
                               "history": m.history, "config": self.config.to_dict()},
            "setup": self.setup.to_dict(),
            "image": {"source": self.image.source, "shape": list(self.image.shape),
                      "pixel_spacing_mm": list(self.image.pixel_spacing_mm)},
        }

    def summary(self) -> str:
        m = self.modulus_map
        return "\n".join([
            f"elastography: {self.image.source or 'strain image'} ({self.image.shape[0]} x {self.image.shape[1]} px)",
            f"inverse FE: {self.config.elements_axial} x {self.config.elements_lateral} elements of "
            f"{self.config.element_mm} mm under the image"
            + (f", {self.config.elements_lateral + 2 * self.config.padding_elements} across the "
               f"{self.config.tissue_width_mm:g} mm tissue" if self.config.padding_elements else "")
            + f", {m.iterations} iterations ({'converged' if m.converged else 'NOT converged'}) in {m.seconds:.2f} s",
            "fitted phantom (mean +/- sd):",
            self.segmentation.summary(),
        ])


def estimate_from_segmentation(seg: Segmentation, setup: CompressionSetup, source: str = "") -> PhantomEstimate:
    v, sd = seg.values, seg.sd
    return PhantomEstimate(
        skin_modulus_ratio=v["skin_modulus_ratio"], skin_modulus_ratio_sd=sd["skin_modulus_ratio"],
        target_modulus_ratio=v["target_modulus_ratio"], target_modulus_ratio_sd=sd["target_modulus_ratio"],
        skin_thickness_mm=v["skin_thickness_mm"], skin_thickness_sd_mm=sd["skin_thickness_mm"],
        target_depth_mm=v["target_depth_mm"], target_depth_sd_mm=sd["target_depth_mm"],
        target_diameter_mm=v["target_diameter_mm"], target_diameter_sd_mm=sd["target_diameter_mm"],
        offset_mm=v["target_x_mm"] - setup.indentor_x_mm, offset_sd_mm=sd["target_x_mm"],
        gel_modulus_kpa=setup.gel_modulus_kpa, geometry=setup.geometry, support=setup.support, source=source)


def run_elastography(image: StrainImage, setup: CompressionSetup | None = None,
                     config: InverseConfig | None = None) -> ElastographyResult:
    """The whole path from a strain image to the planner's input."""
    setup = setup or CompressionSetup()
    cfg = config or InverseConfig(poisson_ratio=setup.poisson_ratio)
    if cfg.poisson_ratio != setup.poisson_ratio:
        raise ValueError(f"InverseConfig.poisson_ratio ({cfg.poisson_ratio}) differs from CompressionSetup.poisson_ratio "
                         f"({setup.poisson_ratio}); the inverse model uses the set-up's")
    problem = StrainProblem(image, cfg)  # one mesh, operator and data interpolation for both stages
    mmap = reconstruct(image, cfg, problem=problem)
    seg = fit_geometry(image, mmap, cfg, problem=problem)
    return ElastographyResult(image, mmap, seg, estimate_from_segmentation(seg, setup, image.source), setup, cfg)


def save_figure(result: ElastographyResult, path: str | os.PathLike[str]) -> Path:
    """Strain image, modulus map and segmentation overlay side by side (the paper's Fig. 6), atomically."""
    import io

    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    from fem.io import atomic_write_bytes

    img, m, seg = result.image, result.modulus_map, result.segmentation
    zs, xs = img.axes_mm()
    (dz, dx) = img.pixel_spacing_mm
    img_ext = [xs[0] - dx / 2, xs[-1] + dx / 2, zs[-1] + dz / 2, zs[0] - dz / 2]
    zm, xm = m.axes_mm()
    h = m.element_mm
    map_ext = [xm[0] - h / 2, xm[-1] + h / 2, zm[-1] + h / 2, zm[0] - h / 2]
    fig = Figure(figsize=(14, 4.6), constrained_layout=True)
    axes = fig.subplots(1, 3)
    im0 = axes[0].imshow(img.strain, extent=img_ext, cmap="gray", aspect="equal")
    axes[0].set_title("A. axial strain")
    fig.colorbar(im0, ax=axes[0], shrink=0.8, label="strain")
    vmax = max(float(np.percentile(m.modulus, 99.5)), 2.0)
    im1 = axes[1].imshow(m.modulus, extent=map_ext, cmap="viridis", norm=LogNorm(0.5, vmax), aspect="equal")
    axes[1].set_title(f"B. relative modulus ({m.iterations} iterations)")
    bar = fig.colorbar(im1, ax=axes[1], shrink=0.8, label="modulus / gel modulus")
    bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    bar.ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:g}"[0] in "25" else ""))
    axes[2].imshow(m.modulus, extent=map_ext, cmap="gray", norm=LogNorm(0.5, vmax), aspect="equal")
    Z, X = np.meshgrid(zm, xm, indexing="ij")
    for mask, colour, label in ((seg.skin_mask, "tab:orange", "skin"), (seg.target_mask, "tab:red", "target")):
        axes[2].contour(X, Z, mask.astype(float), levels=[0.5], colors=colour, linewidths=1.5)
        axes[2].plot([], [], color=colour, label=label)
    v = seg.values
    axes[2].set_title("C. segmentation (fit)")
    axes[2].legend(loc="lower right", fontsize=8)
    axes[2].text(0.02, 0.02, f"skin {v['skin_modulus_ratio']:.1f}x, {v['skin_thickness_mm']:.2f} mm\n"
                 f"target {v['target_modulus_ratio']:.1f}x, d {v['target_diameter_mm']:.2f} mm at {v['target_depth_mm']:.2f} mm",
                 transform=axes[2].transAxes, color="white", fontsize=8, va="bottom")
    for ax in axes:  # one depth label, on the left: a label beside every panel meets the colourbar before it
        ax.set_xlabel("lateral (mm)")
    axes[0].set_ylabel("depth (mm)")
    for ax in axes[1:]:
        ax.sharey(axes[0])
        ax.tick_params(labelleft=False)
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", dpi=120)
    return atomic_write_bytes(path, buf.getvalue())
