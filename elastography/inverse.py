"""Strain image -> relative Young's modulus map: the paper's iterative plane-stress inverse FE (section II-B).

A regular mesh of bilinear quadrilaterals (120 x 120 of 0.25 mm by default) covers the image from its top
row down, centred laterally. The strain data are interpolated linearly onto the mesh nodes; the axial
displacement they imply (the strain integrated up from the bottom edge) is imposed on the top and bottom
edges, the sides are free. Starting from ``E = 1``, each iteration solves the plane-stress problem and
updates every element's modulus from its stresses and the measured strain,

    E^(i+1) = (sigma_y^i - nu sigma_x^i) / eps_y^data,

the plane-stress Hooke's law solved for ``E``. The map is normalised to the gel (the median of the
elements whose modulus is near the map's mode), and the iteration stops when the RMS over the elements of
the relative change of the normalised modulus falls below ``tolerance``. A reconstruction that does not meet it within
``max_iterations`` raises :class:`ReconstructionError` with the history.

The stiffness is linear in the element moduli, ``K = sum_e E_e K_e``, and every element is the same
rectangle: one element matrix from scikit-fem, a fixed sparsity pattern and one sparse product per
iteration assemble it.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.sparse as sp
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import RegularGridInterpolator
from scipy.ndimage import gaussian_filter
from skfem import Basis, ElementQuad1, ElementVector, MeshQuad

from elastography.forward import plane_stress_lame, plane_stress_stiffness
from elastography.images import StrainImage
from fem.linsolve import solve_spd
from fem.params import Record
from fem.validation import check_number

logger = logging.getLogger(__name__)

MODULUS_RANGE = (1e-3, 1e3)
"""Relative moduli are clipped to this range: a pixel whose strain is near zero or has the wrong sign
(noise) must not make an element infinitely stiff or negative."""


class ReconstructionError(ValueError):
    """The inverse reconstruction did not converge or cannot start; the message says why and what to try."""


@dataclass(frozen=True)
class InverseConfig(Record):
    """Mesh and iteration of the inverse reconstruction (the mesh and the start are the paper's)."""

    record_schema: ClassVar[int] = 1

    elements_axial: int = 120
    elements_lateral: int = 120
    element_mm: float = 0.25
    poisson_ratio: float = 0.3
    tolerance: float = 0.03
    """Stop when the RMS relative change of the elements' normalised moduli falls below this. (Single
    elements at the corners and on the target's rim keep moving long after the map has settled, so the
    largest change is no criterion.)"""
    max_iterations: int = 50
    relaxation: float = 0.5
    """Exponent of the update in log space, ``E <- E (E_paper / E)^relaxation``. 1 is the paper's update
    as printed; on noisy images it does not settle to a 1 % tolerance in 50 iterations and single elements
    fall to the clip at 1e-3, where 0.5 (with ``smoothing_mm``) converges in 10-12
    (``scripts/verify_elastography.py``, contrasts 17.6 and 50)."""
    smoothing_mm: float = 0.5
    """Standard deviation of a Gaussian filter applied to each log update (0: none). It suppresses the
    element-scale (checkerboard) instability that noise excites; the ratios and the geometry the
    toolkit reports come from the parametric fit (:mod:`elastography.segment`), not from this map."""

    def __post_init__(self) -> None:
        name = "InverseConfig"
        check_number(name, "elements_axial", self.elements_axial, 4, 1000, integer=True)
        check_number(name, "elements_lateral", self.elements_lateral, 4, 1000, integer=True)
        check_number(name, "element_mm", self.element_mm, 0.01, 10.0)
        check_number(name, "poisson_ratio", self.poisson_ratio, 0.0, 0.5, high_open=True)
        check_number(name, "tolerance", self.tolerance, 0.0, 1.0, low_open=True)
        check_number(name, "max_iterations", self.max_iterations, 1, 10_000, integer=True)
        check_number(name, "relaxation", self.relaxation, 0.0, 1.0, low_open=True)
        check_number(name, "smoothing_mm", self.smoothing_mm, 0.0, 10.0)

    @property
    def extent_mm(self) -> tuple[float, float]:
        return self.elements_axial * self.element_mm, self.elements_lateral * self.element_mm


@dataclass(frozen=True)
class ModulusMap:
    """The reconstructed relative modulus per element (gel = 1), on the inverse mesh, with its history."""

    modulus: np.ndarray
    """(elements_axial, elements_lateral): row 0 at the top of the image."""
    strain_data: np.ndarray
    """The measured strain at each element's centre (the data the update used)."""
    strain_model: np.ndarray
    """The model's axial strain at each element's centre in the last solve."""
    element_mm: float
    origin_mm: tuple[float, float]
    """Depth and lateral position of element (0, 0)'s centre."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Per iteration: ``max_change``, ``rms_change``, ``strain_misfit`` (RMS relative)."""
    converged: bool = True
    seconds: float = 0.0

    @property
    def iterations(self) -> int:
        return len(self.history)

    def axes_mm(self) -> tuple[np.ndarray, np.ndarray]:
        (z0, x0), h = self.origin_mm, self.element_mm
        return z0 + h * np.arange(self.modulus.shape[0]), x0 + h * np.arange(self.modulus.shape[1])


@dataclass
class _Operator:
    """``K(E)`` for a regular quad mesh: the free-free and free-fixed blocks as sparse products of ``E``."""

    basis: Basis
    ff: sp.csr_matrix
    ff_map: sp.csr_matrix
    fd: sp.csr_matrix
    fd_map: sp.csr_matrix
    free: np.ndarray
    fixed: np.ndarray
    centre: Basis

    def blocks(self, E: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        self.ff.data = self.ff_map @ E
        self.fd.data = self.fd_map @ E
        return self.ff, self.fd


def _pattern(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, elem: np.ndarray, n_elem: int,
             shape: tuple[int, int]) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """A CSR matrix with the pattern of (rows, cols) and the map ``data = map @ E``."""
    keys = rows.astype(np.int64) * shape[1] + cols
    unique, pos = np.unique(keys, return_inverse=True)
    mat = sp.csr_matrix((np.zeros(unique.size), ((unique // shape[1]), (unique % shape[1]))), shape=shape)
    mat.sort_indices()  # CSR order is row-major, so it matches the sorted keys
    mapping = sp.csr_matrix((values, (pos, elem)), shape=(unique.size, n_elem))
    return mat, mapping


def _operator(cfg: InverseConfig) -> _Operator:
    h = cfg.element_mm
    mesh = MeshQuad.init_tensor(h * np.arange(cfg.elements_lateral + 1), h * np.arange(cfg.elements_axial + 1))
    basis = Basis(mesh, ElementVector(ElementQuad1()))
    lam, mu = plane_stress_lame(1.0, cfg.poisson_ratio)
    coo = plane_stress_stiffness.coo_data(basis, lam=lam, mu=mu)
    n_local = basis.Nbfun ** 2
    elem = np.tile(np.arange(mesh.nelements), n_local)  # scikit-fem lays the local pairs out element-fastest
    rows, cols = coo.indices
    top, bottom = np.flatnonzero(np.isclose(mesh.p[1], 0.0)), np.flatnonzero(np.isclose(mesh.p[1], mesh.p[1].max()))
    pin = bottom[np.argmin(np.abs(mesh.p[0, bottom] - 0.5 * mesh.p[0].max()))]
    fixed = np.unique(np.concatenate([basis.nodal_dofs[1, top], basis.nodal_dofs[1, bottom], basis.nodal_dofs[0, [pin]]]))
    is_fixed = np.zeros(basis.N, bool)
    is_fixed[fixed] = True
    free = np.flatnonzero(~is_fixed)
    index = np.full(basis.N, -1)
    index[free] = np.arange(free.size)
    index_d = np.full(basis.N, -1)
    index_d[fixed] = np.arange(fixed.size)
    ff = ~is_fixed[rows] & ~is_fixed[cols]
    fd = ~is_fixed[rows] & is_fixed[cols]
    K_ff, map_ff = _pattern(index[rows[ff]], index[cols[ff]], coo.data[ff], elem[ff], mesh.nelements, (free.size, free.size))
    K_fd, map_fd = _pattern(index[rows[fd]], index_d[cols[fd]], coo.data[fd], elem[fd], mesh.nelements, (free.size, fixed.size))
    # One point at the reference square's centre: a rule of order 1 for quadrilaterals is 2 x 2 Gauss, whose
    # first point lies 0.29 of an element off the centre and shifted every reconstruction to one side.
    centre = Basis(mesh, ElementVector(ElementQuad1()), quadrature=(np.array([[0.5], [0.5]]), np.array([1.0])))
    return _Operator(basis, K_ff, map_ff, K_fd, map_fd, free, fixed, centre)


def normalise_to_gel(E: np.ndarray) -> float:
    """The gel's modulus: the median of the elements within a factor 1.5 of the map's mode (log scale)."""
    logE = np.log(E)
    hist, edges = np.histogram(logE, bins=60)
    peak = 0.5 * (edges[np.argmax(hist)] + edges[np.argmax(hist) + 1])
    near = np.abs(logE - peak) < np.log(1.5)
    return float(np.exp(np.median(logE[near])))


class StrainProblem:
    """The inverse mesh laid over a strain image: the data at the elements and the boundary displacements.

    ``model_strain(E)`` solves the plane-stress problem for element moduli ``E`` (scikit-fem's element
    order) and returns the model's axial strain and lateral/axial stresses at the element centres, with
    compression positive as in ``strain_data``.
    """

    def __init__(self, image: StrainImage, cfg: InverseConfig) -> None:
        depth, width = cfg.extent_mm
        (dz, dx), (z0, x0) = image.pixel_spacing_mm, image.origin_mm
        img_depth, img_width = image.extent_mm
        if depth > img_depth + 1e-9 or width > img_width + 1e-9:
            raise ReconstructionError(
                f"the inverse mesh ({cfg.elements_axial} x {cfg.elements_lateral} elements of {cfg.element_mm} mm = "
                f"{depth:g} x {width:g} mm) is larger than the strain image ({image.shape[0]} x {image.shape[1]} "
                f"pixels of {dz} x {dx} mm = {img_depth:g} x {img_width:g} mm); use fewer or smaller elements")
        compression = float(np.median(image.strain))
        if compression == 0:
            raise ReconstructionError("the strain image's median strain is 0: no compression to invert")
        self.cfg = cfg
        self.sign = math.copysign(1.0, compression)
        """The data's sign of compression (ultrasound reports it negative); the computation uses positive."""
        self.top_mm = z0 - 0.5 * dz
        self.left_mm = x0 - 0.5 * dx + 0.5 * (img_width - width)
        self.extent_mm = (depth, width)
        zs, xs = image.axes_mm()
        interp = RegularGridInterpolator((zs, xs), self.sign * image.strain, bounds_error=False, fill_value=None)
        self.op = op = _operator(cfg)
        mesh = self.mesh = op.basis.mesh
        eps_nodes = interp(np.column_stack([self.top_mm + mesh.p[1], self.left_mm + mesh.p[0]]))
        eps_elem = eps_nodes[mesh.t].mean(axis=0)  # the bilinear interpolant at each element's centre
        wrong_sign = float(np.mean(eps_elem <= 0))
        if wrong_sign > 0.2:
            raise ReconstructionError(f"{100 * wrong_sign:.0f} % of the image has extension where the rest is "
                                      "compressed; a strain image of one compression step was expected")
        self.strain_data = np.maximum(eps_elem, 1e-3 * float(np.median(np.abs(eps_elem))))
        # The top edge is the compressor's flat face: one axial displacement for all of it. The bottom edge
        # lies inside the tissue: each column's bottom moves less than the top by the column's integrated
        # strain. (The depth axis points down, so compression moves the top down: +.)
        lat = np.unique(mesh.p[0])
        col_of, row_of = np.searchsorted(lat, mesh.p[0]), np.rint(mesh.p[1] / cfg.element_mm).astype(int)
        grid = np.zeros((cfg.elements_axial + 1, lat.size))
        grid[row_of, col_of] = eps_nodes
        shortening = cumulative_trapezoid(grid, dx=cfg.element_mm, axis=0, initial=0.0)
        u_axial = shortening[-1].max() - shortening
        self._u = np.zeros(op.basis.N)
        self._u[op.basis.nodal_dofs[1]] = u_axial[row_of, col_of]
        self._u_fixed = self._u[op.fixed]
        centre = mesh.p[:, mesh.t].mean(axis=1)
        self._rows, self._cols = np.floor(centre[::-1] / cfg.element_mm).astype(int)
        self.centres_mm = (self.top_mm + centre[1], self.left_mm + centre[0])

    def to_grid(self, values: np.ndarray) -> np.ndarray:
        """Element values -> an (axial, lateral) image, row 0 at the top."""
        grid = np.empty((self.cfg.elements_axial, self.cfg.elements_lateral))
        grid[self._rows, self._cols] = values
        return grid

    def from_grid(self, grid: np.ndarray) -> np.ndarray:
        return grid[self._rows, self._cols]

    @property
    def strain_data_grid(self) -> np.ndarray:
        return self.to_grid(self.strain_data)

    def model_strain(self, E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Axial strain (compression positive), lateral and axial stress at the element centres."""
        K_ff, K_fd = self.op.blocks(E)
        self._u[self.op.free] = solve_spd(K_ff, -(K_fd @ self._u_fixed))
        grad = self.op.centre.interpolate(self._u).grad[:, :, :, 0]  # (2, 2, n_elements)
        eps_x, eps_z = grad[0, 0], grad[1, 1]
        lam, mu = plane_stress_lame(E, self.cfg.poisson_ratio)
        tr = eps_x + eps_z
        return -eps_z, 2 * mu * eps_x + lam * tr, 2 * mu * eps_z + lam * tr

    def model_strain_grid(self, E_grid: np.ndarray) -> np.ndarray:
        return self.to_grid(self.model_strain(self.from_grid(E_grid))[0])


def strain_problem(image: StrainImage, config: InverseConfig | None = None) -> StrainProblem:
    return StrainProblem(image, config or InverseConfig())


def reconstruct(image: StrainImage, config: InverseConfig | None = None, *, strict: bool = True,
                problem: StrainProblem | None = None) -> ModulusMap:
    """The relative modulus map of ``image`` (see the module docstring).

    A reconstruction that misses the tolerance raises ``ReconstructionError``, or with ``strict=False`` comes
    back with ``converged=False`` (to look at it). ``problem`` (the same image and config) saves rebuilding it.
    """
    cfg = config or InverseConfig()
    t0 = time.perf_counter()
    prob = problem or StrainProblem(image, cfg)
    eps_data = prob.strain_data
    E = np.ones(prob.mesh.nelements)
    history: list[dict[str, float]] = []
    eps_model = np.zeros_like(E)
    E_norm_old = E
    converged = False
    for it in range(cfg.max_iterations):
        eps_model, sig_x, sig_z = prob.model_strain(E)
        # The paper's update, eq. (1); sigma_z is negative in compression, eps_data positive here.
        E_paper = np.clip(-(sig_z - cfg.poisson_ratio * sig_x) / eps_data, *MODULUS_RANGE)
        step = np.log(E_paper / E)
        if cfg.smoothing_mm > 0:
            step = prob.from_grid(gaussian_filter(prob.to_grid(step), cfg.smoothing_mm / cfg.element_mm, mode="nearest"))
        E_new = E * np.exp(cfg.relaxation * step)
        E_norm = E_new / normalise_to_gel(E_new)
        change = np.abs(E_norm / E_norm_old - 1.0)
        misfit = float(np.sqrt(np.mean(((eps_model - eps_data) / eps_data) ** 2)))
        history.append({"max_change": float(change.max()), "rms_change": float(np.sqrt(np.mean(change ** 2))),
                        "strain_misfit": misfit})
        logger.debug("inverse iteration %d: RMS change %.3g, strain misfit %.3g", it + 1, history[-1]["rms_change"], misfit)
        E, E_norm_old = E_new, E_norm
        if history[-1]["rms_change"] < cfg.tolerance:
            converged = True
            break
    seconds = time.perf_counter() - t0
    if not converged and strict:
        last = history[-1]
        raise ReconstructionError(
            f"the inverse reconstruction did not converge in {cfg.max_iterations} iterations: the RMS modulus "
            f"change was still {last['rms_change']:.3g} (tolerance {cfg.tolerance:g}), strain misfit "
            f"{last['strain_misfit']:.3g}; the last RMS changes: "
            + ", ".join(f"{h['rms_change']:.3g}" for h in history[-5:])
            + ". Try more iterations (max_iterations), a looser tolerance, more damping (relaxation) or a "
            "smoother strain image")
    E_norm = E / normalise_to_gel(E)
    return ModulusMap(
        modulus=prob.to_grid(E_norm), strain_data=prob.to_grid(eps_data * prob.sign),
        strain_model=prob.to_grid(eps_model * prob.sign), element_mm=cfg.element_mm,
        origin_mm=(float(prob.centres_mm[0].min()), float(prob.centres_mm[1].min())),
        history=history, converged=converged, seconds=seconds)
