"""Modulus map -> skin, gel and target: the phantom's geometry and modulus ratios, each with an uncertainty.

Two stages. First the reconstructed map is segmented: the skin is what stays stiffer than a threshold
from the top edge down, the target the largest stiff region that does not touch the top; thresholds sit
halfway (in log modulus) between the gel (1) and each region's own level. Then a parametric fit refines
the six numbers the planner needs: the inverse FE mesh is given a piecewise-constant modulus (skin layer
of thickness ``t``, a disk of centre ``(depth, x)`` and diameter ``d``, ratios to the gel) and
``scipy.optimize.least_squares`` fits them to the measured strain (the residual is ``log(eps_model /
eps_data)``, so relative noise weighs alike everywhere). The fit is well-posed where the free-form map
is not (the map's update has no unique fixed point for one strain component), which is why the numbers
come from it. Their standard deviations add, in quadrature, the fit's statistical one (from the
covariance ``s^2 (J^T J)^-1``) and a systematic one that the statistics cannot see (the inverse model's
free sides and interpolated data): the element size's quantisation ``h / sqrt(12)`` for the lengths and
``SYSTEMATIC_RATIO_REL`` of the ratios, the size of the errors measured on synthetic phantoms
(``scripts/verify_elastography.py``: up to 6.1 % at contrast 50, so 7 %).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares

from elastography.images import StrainImage
from elastography.inverse import InverseConfig, ModulusMap, ReconstructionError, StrainProblem, strain_problem

logger = logging.getLogger(__name__)

PARAMETERS = ("skin_thickness_mm", "target_depth_mm", "target_x_mm", "target_diameter_mm",
              "skin_modulus_ratio", "target_modulus_ratio")
FRAME_ELEMENTS = 2
"""Elements next to the mesh's sides and bottom left out of the fit: the inverse model's boundary
conditions there (free sides, data-driven bottom) are the least like the tissue's."""
SYSTEMATIC_RATIO_REL = 0.07
MAX_EVALUATIONS = 200
NOISE_FLOOR_REL = 0.05
"""The residual is ``log(eps_model + f) - log(eps_data + f)`` with ``f`` this fraction of the median strain:
relative (log) where the strain is large, so relative noise weighs alike everywhere; and where a stiff
region's small strain sits in additive noise, ``f`` keeps noisy near-zero data from dominating."""
ROBUST_SCALE = 0.1
"""Residuals (in log strain) beyond this weigh less (soft L1): the elements that straddle an interface,
where the data are interpolated across the jump, must not pull the geometry."""


@dataclass(frozen=True)
class Segmentation:
    """The fitted phantom cross-section: values and standard deviations of ``PARAMETERS``."""

    values: dict[str, float]
    sd: dict[str, float]
    initial: dict[str, float]
    """The values read off the modulus map (the fit's start)."""
    skin_mask: np.ndarray
    target_mask: np.ndarray
    """Masks on the modulus map's grid, from the fitted geometry."""
    residual_rms: float
    """RMS of the relative strain residual after the fit (about the relative strain noise)."""
    evaluations: int
    history: list[float] = field(default_factory=list)

    def summary(self) -> str:
        lines = []
        for p in PARAMETERS:
            unit = " mm" if p.endswith("_mm") else ""
            lines.append(f"  {p:<22} {self.values[p]:8.3f} +/- {self.sd[p]:.3f}{unit}   (map: {self.initial[p]:.3f})")
        return "\n".join(lines)


def _largest_component(mask: np.ndarray) -> np.ndarray:
    labels, n = ndimage.label(mask)
    if n == 0:
        return mask & False
    sizes = ndimage.sum(mask, labels, index=np.arange(1, n + 1))
    return labels == (1 + int(np.argmax(sizes)))


def initial_geometry(mmap: ModulusMap) -> dict[str, float]:
    """Skin thickness, target centre and diameter, and both ratios read off the modulus map."""
    E = mmap.modulus
    h = mmap.element_mm
    z, x = mmap.axes_mm()
    logE = np.log(E)
    # Skin: per column, the run of stiff elements from the top; threshold halfway to the top rows' level.
    top_level = float(np.median(logE[:2]))
    if top_level < math.log(1.5):
        raise ReconstructionError("no skin layer found: the modulus map's top rows are no stiffer than the gel "
                                  f"(median ratio {math.exp(top_level):.2f})")
    stiff = logE > 0.5 * top_level
    run = np.argmin(np.vstack([stiff, np.zeros((1, E.shape[1]), bool)]), axis=0)  # first soft row per column
    skin_t = float(np.median(run)) * h
    skin_mask = np.arange(E.shape[0])[:, None] < run[None, :]
    skin_level = float(np.exp(np.median(logE[skin_mask]))) if skin_mask.any() else math.exp(top_level)
    # Target: largest stiff region below the skin, by an iterated halfway threshold.
    below = ~skin_mask
    below[: max(1, int(round(skin_t / h)) + 2)] = False
    level = math.log(3.0)
    target = np.zeros_like(stiff)
    for _ in range(3):
        target = _largest_component((logE > 0.5 * level) & below)
        if not target.any():
            break
        level = float(np.median(logE[target]))
    if not target.any() or target.sum() < 4:
        raise ReconstructionError("no target found: no region below the skin is stiffer than the gel by more than "
                                  "a factor 1.7; is there an inclusion in the image?")
    Z, X = np.meshgrid(z, x, indexing="ij")
    area = float(target.sum()) * h * h
    core = ndimage.binary_erosion(target, iterations=2)
    return {
        "skin_thickness_mm": skin_t,
        "target_depth_mm": float(Z[target].mean()),
        "target_x_mm": float(X[target].mean()),
        "target_diameter_mm": 2.0 * math.sqrt(area / math.pi),
        "skin_modulus_ratio": skin_level,
        "target_modulus_ratio": float(np.exp(np.median(logE[core if core.any() else target]))),
    }


def _masks(values: dict[str, float], z: np.ndarray, x: np.ndarray, h: float, top: float) -> tuple[np.ndarray, np.ndarray]:
    """Area fractions of skin and target per element (a linear ramp one element wide across each edge);
    the skin's thickness counts from ``top``, the mesh's top edge (the compressor's face)."""
    Z, X = np.meshgrid(z, x, indexing="ij")
    skin = np.clip((top + values["skin_thickness_mm"] - (Z - 0.5 * h)) / h, 0.0, 1.0)
    r = 0.5 * values["target_diameter_mm"]
    d = np.hypot(Z - values["target_depth_mm"], X - values["target_x_mm"])
    target = np.clip(0.5 + (r - d) / h, 0.0, 1.0)
    return skin, target * (1.0 - skin)


def _as_sampled(grid: np.ndarray) -> np.ndarray:
    """The model's centre strains smoothed as the data were: onto the nodes, then averaged per element.

    The data reached the elements through linear interpolation onto the nodes and the mean of each
    element's four nodes; doing the same to the model (a [1, 2, 1] / 4 filter along each axis) keeps an
    interface's blur from biasing the fitted edges.
    """
    return ndimage.correlate1d(ndimage.correlate1d(grid, [0.25, 0.5, 0.25], axis=0, mode="nearest"),
                               [0.25, 0.5, 0.25], axis=1, mode="nearest")


def fit_geometry(image: StrainImage, mmap: ModulusMap, config: InverseConfig | None = None,
                 initial: dict[str, float] | None = None, problem: StrainProblem | None = None) -> Segmentation:
    """Refine the map's geometry and ratios by fitting the parametric phantom to the strain data."""
    cfg = config or InverseConfig()
    problem = problem or strain_problem(image, cfg)
    z, x = mmap.axes_mm()
    h = cfg.element_mm
    top = problem.top_mm
    start = initial or initial_geometry(mmap)
    keep = np.zeros(mmap.modulus.shape, bool)
    keep[: -FRAME_ELEMENTS, FRAME_ELEMENTS:-FRAME_ELEMENTS] = True
    floor = NOISE_FLOOR_REL * float(np.median(problem.strain_data_grid))
    log_data = np.log(np.maximum(problem.strain_data_grid[keep], 0.0) + floor)
    history: list[float] = []

    def unpack(theta: np.ndarray) -> dict[str, float]:
        t, depth, xc, diam, ls, lt = (float(v) for v in theta)
        return {"skin_thickness_mm": t, "target_depth_mm": depth, "target_x_mm": xc, "target_diameter_mm": diam,
                "skin_modulus_ratio": math.exp(ls), "target_modulus_ratio": math.exp(lt)}

    def residual(theta: np.ndarray) -> np.ndarray:
        v = unpack(theta)
        skin, target = _masks(v, z, x, h, top)
        E = 1.0 + skin * (v["skin_modulus_ratio"] - 1.0) + target * (v["target_modulus_ratio"] - 1.0)
        eps = _as_sampled(problem.model_strain_grid(E))
        r = np.log(np.maximum(eps[keep], 0.0) + floor) - log_data
        history.append(float(np.sqrt(np.mean(r ** 2))))
        return r

    theta0 = np.array([start["skin_thickness_mm"], start["target_depth_mm"], start["target_x_mm"],
                       start["target_diameter_mm"], math.log(start["skin_modulus_ratio"]),
                       math.log(start["target_modulus_ratio"])])
    depth, width = problem.extent_mm
    left = problem.left_mm
    lower = np.array([0.5 * h, top, left, 2 * h, math.log(1.01), math.log(1.01)])
    upper = np.array([0.3 * depth, top + depth, left + width, depth, math.log(1e3), math.log(1e3)])
    theta0 = np.clip(theta0, lower + 1e-6, upper - 1e-6)
    fit = least_squares(residual, theta0, bounds=(lower, upper), x_scale=np.array([h, h, h, h, 0.1, 0.1]),
                        diff_step=1e-3, xtol=1e-6, ftol=1e-8, max_nfev=MAX_EVALUATIONS, loss="soft_l1", f_scale=ROBUST_SCALE)
    values = unpack(fit.x)
    if fit.status == 0:
        raise ReconstructionError(f"the elastography fit did not converge in {MAX_EVALUATIONS} evaluations "
                                  f"(residual RMS {history[0]:.3g} -> {history[-1]:.3g}); the map's segmentation "
                                  f"was {start}")
    stuck = [PARAMETERS[i] for i in np.flatnonzero(fit.active_mask)]
    if stuck:
        raise ReconstructionError(f"the elastography fit ended on the bound of {', '.join(stuck)} "
                                  f"({', '.join(f'{p} = {values[p]:.3g}' for p in stuck)}): the skin or the target "
                                  "does not fit inside the reconstructed region; check the image's origin and extent")
    n, k = fit.fun.size, fit.x.size
    # With a robust loss, least_squares returns the Jacobian scaled by the loss; 2 cost is the matching
    # sum of squares, so s^2 (J^T J)^-1 is the robust fit's covariance.
    s2 = 2.0 * float(fit.cost) / max(n - k, 1)
    try:
        cov = s2 * np.linalg.inv(fit.jac.T @ fit.jac)
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    sd_theta = np.sqrt(np.maximum(np.diag(cov), 0.0))
    quant = h / math.sqrt(12.0)
    sd = {p: math.hypot(s, quant) for p, s in zip(PARAMETERS[:4], sd_theta[:4])}
    for p, s_log in (("skin_modulus_ratio", sd_theta[4]), ("target_modulus_ratio", sd_theta[5])):
        sd[p] = values[p] * math.hypot(s_log, SYSTEMATIC_RATIO_REL)
    skin, target = _masks(values, z, x, h, top)
    logger.info("elastography fit: %d evaluations, residual RMS %.3g -> %.3g", fit.nfev, history[0], history[-1])
    return Segmentation(values=values, sd=sd, initial=start, skin_mask=skin >= 0.5, target_mask=target >= 0.5,
                        residual_rms=float(np.sqrt(np.mean(fit.fun ** 2))), evaluations=int(fit.nfev), history=history)
