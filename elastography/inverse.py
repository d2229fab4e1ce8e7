"""Strain image -> relative Young's modulus map: the paper's iterative plane-stress inverse FE (section II-B).

A regular mesh of bilinear quadrilaterals (120 x 120 of 0.25 mm by default) covers the image from its top
row down, centred laterally, and continues beside it to the tissue's width (``tissue_width_mm``), where its
free sides are. The strain data are interpolated linearly onto the mesh nodes (beyond the image, as at its
edge); the axial displacement they imply (the strain integrated up from the bottom edge) is imposed on the
top and bottom edges. Starting from ``E = 1``, each iteration solves the plane-stress problem and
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
from scipy.ndimage import gaussian_filter
from skfem import Basis, ElementQuad1, ElementVector, MeshQuad

from elastography.forward import plane_stress_lame, plane_stress_stiffness, probe_matrix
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
    as printed; on noisy images it takes 21 iterations to a 1 % tolerance and single elements fall to the
    clip at 1e-3, where 0.5 (with ``smoothing_mm``) converges in 10-11 and stays above 0.7
    (``scripts/verify_elastography.py``, contrasts 17.6 and 50)."""
    smoothing_mm: float = 0.5
    """Standard deviation of a Gaussian filter applied to each log update (0: none). It suppresses the
    element-scale (checkerboard) instability that noise excites; the ratios and the geometry the
    toolkit reports come from the parametric fit (:mod:`elastography.segment`), not from this map."""

    tissue_width_mm: float = 40.0
    """Lateral extent of the compressed tissue, centred on the image (the paper's phantom: a 40 mm cube).
    The mesh spans it: beyond the image's sides each row's data continue as at the nearest edge, so the
    model's free sides lie where the tissue's do. A stiff skin's lateral stress, and with it the skin ratio
    the fit reads, depends on them: modelling a 30 mm image of the 40 mm cube with free sides at the image's
    edges read the skin ratio 5 % low on average and up to 8 % (``scripts/elastography_bias.py``). A width
    at most the image's ends the mesh at the image's sides (the paper's model)."""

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
        image = self.elements_lateral * self.element_mm
        check_number(name, "tissue_width_mm", self.tissue_width_mm, 0.0, 200.0)  # a breast is narrower
        if 0.0 < self.tissue_width_mm < image:
            raise ValueError(f"{name}.tissue_width_mm: got {self.tissue_width_mm:g}; expected 0 (the mesh ends at "
                             f"the image's sides) or at least the image's width, {image:g} mm")

    @property
    def extent_mm(self) -> tuple[float, float]:
        """Depth and width of the part of the mesh under the image (the part with data)."""
        return self.elements_axial * self.element_mm, self.elements_lateral * self.element_mm

    @property
    def padding_elements(self) -> int:
        """Elements on each side of the image's part that extend the mesh to ``tissue_width_mm``."""
        return max(0, int(round(0.5 * (self.tissue_width_mm / self.element_mm - self.elements_lateral))))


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
    """The operator on the whole mesh: lateral node coordinates from ``-pad h`` to ``(n + pad) h``, the image's
    part from 0 to ``n h``."""
    h, pad = cfg.element_mm, cfg.padding_elements
    mesh = MeshQuad.init_tensor(h * np.arange(-pad, cfg.elements_lateral + pad + 1), h * np.arange(cfg.elements_axial + 1))
    basis = Basis(mesh, ElementVector(ElementQuad1()))
    lam, mu = plane_stress_lame(1.0, cfg.poisson_ratio)
    coo = plane_stress_stiffness.coo_data(basis, lam=lam, mu=mu)
    n_local = basis.Nbfun ** 2
    elem = np.tile(np.arange(mesh.nelements), n_local)  # scikit-fem lays the local pairs out element-fastest
    rows, cols = coo.indices
    top, bottom = np.flatnonzero(np.isclose(mesh.p[1], 0.0)), np.flatnonzero(np.isclose(mesh.p[1], mesh.p[1].max()))
    pin = bottom[np.argmin(np.abs(mesh.p[0, bottom] - 0.5 * cfg.elements_lateral * h))]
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

    Element values live on the whole mesh (the image's part and the padding beside it that reaches
    ``tissue_width_mm``); ``to_grid`` lays them out as an (axial, lateral) image of the whole mesh and
    ``view`` cuts the image's part from such a grid. ``model_strain(E)`` solves the plane-stress problem
    for element moduli ``E`` (scikit-fem's element order) and returns the model's axial strain and
    lateral/axial stresses at the element centres, with compression positive as in ``strain_data``.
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
        """Lateral position of the image part's left edge (mesh coordinate 0)."""
        self.extent_mm = (depth, width)
        h, pad = cfg.element_mm, cfg.padding_elements
        self.image = image
        self.op = op = _operator(cfg)
        mesh = self.mesh = op.basis.mesh
        # Pixels -> elements: bilinear interpolation onto the nodes (beyond the image's sides the data continue
        # as at its edge), then each element's mean of its four nodes (the interpolant at its centre).
        zs, xs = image.axes_mm()
        nodes = _bilinear(zs, xs, self.top_mm + mesh.p[1], self.left_mm + np.clip(mesh.p[0], 0.0, width))
        mean = sp.csr_matrix((np.full(mesh.t.size, 0.25), (np.tile(np.arange(mesh.nelements), mesh.t.shape[0]), mesh.t.ravel())),
                             shape=(mesh.nelements, mesh.nvertices))
        self._to_elements = (mean @ nodes).tocsr()
        eps_nodes = nodes @ (self.sign * image.strain.ravel())
        eps_elem = self._to_elements @ (self.sign * image.strain.ravel())
        centre = mesh.p[:, mesh.t].mean(axis=1)
        self._rows, self._cols = np.floor(centre[1] / h).astype(int), np.floor(centre[0] / h).astype(int) + pad
        self.view = np.s_[:, pad:pad + cfg.elements_lateral]
        """The image's part of a whole-mesh grid."""
        self.in_view = (self._cols >= pad) & (self._cols < pad + cfg.elements_lateral)
        wrong_sign = float(np.mean(eps_elem[self.in_view] <= 0))
        if wrong_sign > 0.2:
            raise ReconstructionError(f"{100 * wrong_sign:.0f} % of the image has extension where the rest is "
                                      "compressed; a strain image of one compression step was expected")
        self.strain_data = np.maximum(eps_elem, 1e-3 * float(np.median(np.abs(eps_elem))))
        # The top edge is the compressor's flat face: one axial displacement for all of it. The bottom edge
        # lies inside the tissue: each column's bottom moves less than the top by the column's integrated
        # strain. (The depth axis points down, so compression moves the top down: +.)
        lat = np.unique(mesh.p[0])
        col_of, row_of = np.searchsorted(lat, mesh.p[0]), np.rint(mesh.p[1] / h).astype(int)
        grid = np.zeros((cfg.elements_axial + 1, lat.size))
        grid[row_of, col_of] = eps_nodes
        shortening = cumulative_trapezoid(grid, dx=h, axis=0, initial=0.0)
        u_axial = shortening[-1].max() - shortening
        self._u = np.zeros(op.basis.N)
        self._u[op.basis.nodal_dofs[1]] = u_axial[row_of, col_of]
        self._u_fixed = self._u[op.fixed]
        self.centres_mm = (self.top_mm + centre[1], self.left_mm + centre[0])
        self._imaging: sp.csr_matrix | None = None

    def to_grid(self, values: np.ndarray) -> np.ndarray:
        """Element values -> an (axial, lateral) image of the whole mesh, row 0 at the top."""
        grid = np.empty((self.cfg.elements_axial, self.cfg.elements_lateral + 2 * self.cfg.padding_elements))
        grid[self._rows, self._cols] = values
        return grid

    def from_grid(self, grid: np.ndarray) -> np.ndarray:
        return grid[self._rows, self._cols]

    def axes_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth and lateral position of the whole mesh's element centres (the grid's rows and columns)."""
        h, pad = self.cfg.element_mm, self.cfg.padding_elements
        return (self.top_mm + h * (np.arange(self.cfg.elements_axial) + 0.5),
                self.left_mm + h * (np.arange(self.cfg.elements_lateral + 2 * pad) - pad + 0.5))

    @property
    def strain_data_grid(self) -> np.ndarray:
        """The data on the image's part of the mesh."""
        return self.to_grid(self.strain_data)[self.view]

    def displacement(self, E: np.ndarray) -> np.ndarray:
        """The plane-stress displacement dofs for element moduli ``E`` (the boundary values imposed)."""
        K_ff, K_fd = self.op.blocks(E)
        self._u[self.op.free] = solve_spd(K_ff, -(K_fd @ self._u_fixed))
        return self._u

    def model_strain(self, E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Axial strain (compression positive), lateral and axial stress at the element centres."""
        grad = self.op.centre.interpolate(self.displacement(E)).grad[:, :, :, 0]  # (2, 2, n_elements)
        eps_x, eps_z = grad[0, 0], grad[1, 1]
        lam, mu = plane_stress_lame(E, self.cfg.poisson_ratio)
        tr = eps_x + eps_z
        return -eps_z, 2 * mu * eps_x + lam * tr, 2 * mu * eps_z + lam * tr

    def model_strain_grid(self, E_grid: np.ndarray) -> np.ndarray:
        """Whole-mesh grid of moduli -> whole-mesh grid of the model's axial strain."""
        return self.to_grid(self.model_strain(self.from_grid(E_grid))[0])

    def imaged_strain_grid(self, E_grid: np.ndarray) -> np.ndarray:
        """The model's axial strain as the data reached the elements (whole-mesh grids, compression +).

        Each pixel of the image gets the model's mean strain over its area (exact: the bilinear element's
        axial strain is linear across each element), and those pixels go to the elements as the data did.
        Comparing the centre strains with data that went through the pixels instead biased the fitted
        skin thickness and target diameter (up to 0.05 mm, ``scripts/elastography_bias.py --ablation``).
        """
        if self._imaging is None:
            self._imaging = (self._to_elements @ _pixel_strain_operator(self)).tocsr()
        return self.to_grid(self._imaging @ self.displacement(self.from_grid(E_grid)))


def _bilinear(zs: np.ndarray, xs: np.ndarray, z: np.ndarray, x: np.ndarray) -> sp.csr_matrix:
    """Weights of the bilinear interpolation from a regular grid (``zs``, ``xs``; C order) to points,
    extrapolated linearly beyond the outermost grid points: as a matrix, so that the data and the
    model's imaged strain reach the elements through one and the same operator."""
    nz, nx = zs.size, xs.size
    fz, fx = (z - zs[0]) / (zs[1] - zs[0]), (x - xs[0]) / (xs[1] - xs[0])
    iz, ix = np.clip(np.floor(fz).astype(int), 0, nz - 2), np.clip(np.floor(fx).astype(int), 0, nx - 2)
    tz, tx = fz - iz, fx - ix
    n = z.size
    rows = np.tile(np.arange(n), 4)
    cols = np.concatenate([(iz + a) * nx + ix + b for a in (0, 1) for b in (0, 1)])
    vals = np.concatenate([wz * wx for wz in (1 - tz, tz) for wx in (1 - tx, tx)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, nz * nx))


def _overlaps(lo: np.ndarray, width: float, h: float, n: int) -> tuple[np.ndarray, ...]:
    """1D pieces of pixels ``[lo, lo + width)`` cut by the element edges ``k h``: for each piece the
    pixel, the element (clamped to ``0..n-1``), its share of the pixel and its midpoint."""
    pix, elem, share, mid = [], [], [], []
    first, last = np.floor(lo / h).astype(int), np.ceil((lo + width) / h).astype(int)
    for k in range(int((last - first).max())):
        e = first + k
        a, b = np.maximum(lo, e * h), np.minimum(lo + width, (e + 1) * h)
        ok = b > a
        pix.append(np.flatnonzero(ok))
        elem.append(np.clip(e[ok], 0, n - 1))
        share.append((b - a)[ok] / width)
        mid.append(0.5 * (a + b)[ok])
    return tuple(np.concatenate(v) for v in (pix, elem, share, mid))


def _pixel_strain_operator(prob: StrainProblem) -> sp.csr_matrix:
    """Displacement dofs -> the model's axial strain (compression +) averaged over each pixel's area."""
    cfg, image, basis = prob.cfg, prob.image, prob.op.basis
    (dz, dx), h, pad = image.pixel_spacing_mm, cfg.element_mm, cfg.padding_elements
    zs, xs = image.axes_mm()
    n_lat = cfg.elements_lateral + 2 * pad
    zp, ze, zw, zm = _overlaps(zs - 0.5 * dz - prob.top_mm, dz, h, cfg.elements_axial)
    xp, xe, xw, xm = _overlaps(xs - 0.5 * dx - prob.left_mm + pad * h, dx, h, n_lat)
    pixel = (zp[:, None] * xs.size + xp[None, :]).ravel()
    grid = np.empty((cfg.elements_axial, n_lat), dtype=np.int64)
    grid[prob._rows, prob._cols] = np.arange(prob.mesh.nelements)
    cells = grid[ze[:, None], xe[None, :]].ravel()
    weight = (zw[:, None] * xw[None, :]).ravel()
    # The piece's midpoint, kept inside its element (a pixel beyond the mesh takes the nearest element's strain).
    pz, px = np.broadcast_arrays(np.clip(zm, ze * h, (ze + 1) * h)[:, None],
                                 np.clip(xm - pad * h, (xe - pad) * h, (xe - pad + 1) * h)[None, :])
    pieces = probe_matrix(basis, np.vstack([px.ravel(), pz.ravel()]), cells, gradient=(1, 1))
    to_pixels = sp.csr_matrix((-weight, (pixel, np.arange(pixel.size))), shape=(zs.size * xs.size, pixel.size))
    return (to_pixels @ pieces).tocsr()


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
    eps_data, seen = prob.strain_data, prob.in_view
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
        E_norm = E_new / normalise_to_gel(E_new[seen])
        change = np.abs(E_norm / E_norm_old - 1.0)[seen]
        misfit = float(np.sqrt(np.mean(((eps_model - eps_data) / eps_data)[seen] ** 2)))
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
    E_norm = E / normalise_to_gel(E[seen])
    z, x = prob.axes_mm()
    return ModulusMap(
        modulus=prob.to_grid(E_norm)[prob.view], strain_data=prob.to_grid(eps_data * prob.sign)[prob.view],
        strain_model=prob.to_grid(eps_model * prob.sign)[prob.view], element_mm=cfg.element_mm,
        origin_mm=(float(z[0]), float(x[prob.view[1]][0])),
        history=history, converged=converged, seconds=seconds)
