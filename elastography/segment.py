"""Modulus map -> skin, gel and target: the phantom's geometry and modulus ratios, each with an uncertainty.

Two stages. First the reconstructed map is segmented: the skin is what stays stiffer than a threshold
from the top edge down, the target the largest stiff region that does not touch the top; thresholds sit
halfway (in log modulus) between the gel (1) and each region's own level. Then a parametric fit refines
the six numbers the planner needs: the inverse FE mesh is given a piecewise-constant modulus (skin layer
of thickness ``t``, a disk of centre ``(depth, x)`` and diameter ``d``, ratios to the gel) and
``scipy.optimize.least_squares`` fits them to the measured strain (the residual is ``log(eps_model /
eps_data)``, so relative noise weighs alike everywhere). The fit is well-posed where the free-form map
is not (the map's update has no unique fixed point for one strain component), which is why the numbers
come from it. Their standard deviations add, in quadrature, a statistical one (a sandwich covariance
that counts the residuals' correlation between neighbouring elements) and the inverse model's own error
(``MODEL_ERROR``, measured on noise-free images). Their coverage is measured in
``scripts/elastography_bias.py``.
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
MODEL_ERROR = {"skin_thickness_mm": 0.033, "target_depth_mm": 0.0018, "target_x_mm": 0.0021,
               "target_diameter_mm": 0.0047, "skin_modulus_ratio": 0.024, "target_modulus_ratio": 0.018}
"""The inverse model's own error, added in quadrature to the statistical standard deviations (mm; for the
ratios relative), which no amount of data removes: per parameter the smallest value that makes 68 % of
the 1-sd intervals cover the error on noisy images over Table I from the quadratic-triangle truth
(``scripts/elastography_bias.py``, which checks the coverage on other phantoms). It covers the inverse
model against a plane-stress forward model only; a scanner's own errors (out-of-plane motion, the strain
estimator's bias, an unknown support) come on top."""
CORRELATION_LAG = 2
"""Lags (elements) over which the residuals' autocovariance enters the sandwich covariance: the pixels
one element's data come from reach into the next element but one."""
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
    sd_statistical: dict[str, float]
    """The part of ``sd`` that the data's noise explains (``sd`` adds the model error)."""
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
            lines.append(f"  {p:<22} {self.values[p]:8.3f} +/- {self.sd[p]:.3f}{unit}   (noise alone {self.sd_statistical[p]:.3f}; "
                         f"map: {self.initial[p]:.3f})")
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


def _standard_deviations(fit, keep: np.ndarray, values: dict[str, float]) -> tuple[dict[str, float], dict[str, float]]:  # noqa: ANN001
    """The fit's statistical standard deviations (a sandwich covariance for residuals correlated in
    space) and the totals with the inverse model's own error (``MODEL_ERROR``) added in quadrature.

    The data reach the elements through an interpolation over neighbouring pixels, so the residuals of
    adjacent elements share noise; ``s^2 (J^T J)^-1`` would count each as independent and come out too
    small. The middle of the sandwich sums the residuals' autocovariance over lags up to
    ``CORRELATION_LAG`` elements (``J^T C J`` with ``C`` the empirical, stationary covariance).
    """
    J = fit.jac  # with a robust loss, scaled so that J^T J is the Gauss-Newton Hessian of the cost
    k = J.shape[1]
    r = fit.fun * np.sqrt(np.maximum(2.0 * float(fit.cost), 1e-300) / max(float(fit.fun @ fit.fun), 1e-300))
    grid_r = np.zeros(keep.shape)
    grid_r[keep] = r
    grid_J = np.zeros((k,) + keep.shape)
    grid_J[:, keep] = J.T
    mask = keep.astype(float)
    meat = np.zeros((k, k))
    L = CORRELATION_LAG
    for a in range(-L, L + 1):
        for b in range(-L, L + 1):
            sa, sb = _shifted(a, b)
            pairs = float((mask[sa] * mask[sb]).sum())
            if pairs == 0:
                continue
            c = float((grid_r[sa] * grid_r[sb]).sum()) / pairs
            meat += c * np.einsum("iyx,jyx->ij", grid_J[(slice(None),) + sa], grid_J[(slice(None),) + sb])
    try:
        bread = np.linalg.inv(J.T @ J)
        cov = bread @ meat @ bread
    except np.linalg.LinAlgError:
        cov = np.full((k, k), np.inf)
    sd_theta = np.sqrt(np.maximum(np.diag(cov), 0.0)) * math.sqrt(keep.sum() / max(keep.sum() - k, 1))
    stat = dict(zip(PARAMETERS, (float(v) for v in sd_theta)))
    for p in PARAMETERS[4:]:  # fitted in log: a relative sd
        stat[p] *= values[p]
    return stat, {p: combine_sd(p, stat[p], values[p]) for p in PARAMETERS}


def combine_sd(parameter: str, statistical: float, value: float) -> float:
    """A parameter's standard deviation: its statistical one and the model error in quadrature."""
    model = MODEL_ERROR[parameter] * (value if parameter in PARAMETERS[4:] else 1.0)
    return math.hypot(statistical, model)


def _shifted(a: int, b: int) -> tuple[tuple[slice, slice], tuple[slice, slice]]:
    """Index pairs ``(i, i + (a, b))`` of a 2D grid as two slices."""
    def one(d: int) -> tuple[slice, slice]:
        return (slice(0, -d), slice(d, None)) if d > 0 else (slice(-d, None), slice(0, d or None))
    (a0, a1), (b0, b1) = one(a), one(b)
    return (a0, b0), (a1, b1)


def phantom_moduli(skin: np.ndarray, target: np.ndarray, values: dict[str, float]) -> np.ndarray:
    """Element moduli of the parametric phantom: the area-weighted harmonic mean of gel, skin and target.

    A bilinear element cut by an interface cannot kink there, so it is stiffer than the mean of its
    materials' moduli says; the harmonic mean (the series bound) compensates. Measured on noise-free
    images over Table I (``scripts/elastography_bias.py --ablation``): target diameters read 0.19 mm small on
    average with the arithmetic mean, 0.09 mm with the geometric, and within 0.01 mm with the harmonic.
    """
    gel = np.clip(1.0 - skin - target, 0.0, 1.0)
    return 1.0 / (gel + skin / values["skin_modulus_ratio"] + target / values["target_modulus_ratio"])


def fit_geometry(image: StrainImage, mmap: ModulusMap, config: InverseConfig | None = None,
                 initial: dict[str, float] | None = None, problem: StrainProblem | None = None) -> Segmentation:
    """Refine the map's geometry and ratios by fitting the parametric phantom to the strain data."""
    cfg = config or InverseConfig()
    problem = problem or strain_problem(image, cfg)
    z, x = problem.axes_mm()  # the whole mesh: the parametric phantom continues beside the image
    h = cfg.element_mm
    top = problem.top_mm
    start = initial or initial_geometry(mmap)
    keep = np.zeros(mmap.modulus.shape, bool)
    keep[: -FRAME_ELEMENTS, FRAME_ELEMENTS:-FRAME_ELEMENTS] = True
    data = problem.strain_data_grid
    floor = NOISE_FLOOR_REL * float(np.median(data))
    log_data = np.log(np.maximum(data[keep], 0.0) + floor)
    history: list[float] = []

    def unpack(theta: np.ndarray) -> dict[str, float]:
        t, depth, xc, diam, ls, lt = (float(v) for v in theta)
        return {"skin_thickness_mm": t, "target_depth_mm": depth, "target_x_mm": xc, "target_diameter_mm": diam,
                "skin_modulus_ratio": math.exp(ls), "target_modulus_ratio": math.exp(lt)}

    def residual(theta: np.ndarray) -> np.ndarray:
        v = unpack(theta)
        skin, target = _masks(v, z, x, h, top)
        eps = problem.imaged_strain_grid(phantom_moduli(skin, target, v))[problem.view]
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
    sd_stat, sd = _standard_deviations(fit, keep, values)
    skin, target = (m[problem.view] for m in _masks(values, z, x, h, top))
    logger.info("elastography fit: %d evaluations, residual RMS %.3g -> %.3g", fit.nfev, history[0], history[-1])
    return Segmentation(values=values, sd=sd, initial=start, sd_statistical=sd_stat, skin_mask=skin >= 0.5, target_mask=target >= 0.5,
                        residual_rms=float(np.sqrt(np.mean(fit.fun ** 2))), evaluations=int(fit.nfev), history=history)
