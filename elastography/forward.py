"""2D plane-stress forward model of the elastography compression: the truth that the tests invert.

The phantom's cross-section (gel, a skin layer on top, a circular target) sits between rigid platens; the
top platen moves ``compression_mm`` down (the paper: steps of 1.2 mm on a 40 mm cube). The mesh conforms
to the skin and the target, so it is a different mesh from the inverse model's 120 x 120 quadrilaterals,
in one of two discretisations that share nothing but the boundary conditions: quadratic triangles (``P2``,
gmsh's Frontal-Delaunay) or biquadratic quadrilaterals (``Q2``, gmsh's quadrilateral mesher and
subdivision). Their strain images agree to 0.2 % RMS at the default mesh and 0.11 % refined, closer than
either to its own refinement (``scripts/elastography_bias.py --agreement``), so an error of the inverse
model that one of them shared with it would show against the other. Coordinates: ``x`` lateral (0 at the
centre), ``z`` depth below the skin surface (the top platen), ``z = height_mm`` at the bottom platen.

>>> ph = Phantom2D(target_modulus_ratio=5.0)
>>> ph.target_radius_mm
4.0
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import gmsh
import numpy as np
from scipy.sparse import coo_matrix
from skfem import Basis, BilinearForm, ElementQuad2, ElementTriP2, ElementVector, MeshQuad, MeshTri, asm, condense
from skfem.helpers import ddot, sym_grad, trace

from elastography.images import StrainImage
from fem.linsolve import solve_spd
from fem.mesh import gmsh_model
from fem.params import Record
from fem.validation import check_choice, check_number

PLATENS = ("slip", "bonded")
ELEMENTS = ("P2", "Q2")
MATERIALS = ("gel", "skin", "target")


def plane_stress_lame(E: np.ndarray | float, nu: float) -> tuple[np.ndarray, np.ndarray]:
    """``lambda*`` and ``mu`` of plane stress: ``sigma = 2 mu eps + lambda* tr(eps) I``."""
    E = np.asarray(E, dtype=float)
    return E * nu / (1.0 - nu * nu), E / (2.0 * (1.0 + nu))


@BilinearForm
def plane_stress_stiffness(u, v, w):  # noqa: ANN001, ANN201 - a scikit-fem form
    eps_u, eps_v = sym_grad(u), sym_grad(v)
    return 2.0 * w.mu * ddot(eps_u, eps_v) + w.lam * trace(eps_u) * trace(eps_v)


@dataclass(frozen=True)
class Phantom2D(Record):
    """Cross-section of an elastography phantom; moduli relative to the gel's (gel = 1)."""

    record_schema: ClassVar[int] = 1

    width_mm: float = 40.0
    height_mm: float = 40.0
    skin_thickness_mm: float = 1.5
    target_depth_mm: float = 20.0
    """Depth of the target's centre below the skin surface."""
    target_diameter_mm: float = 8.0
    target_x_mm: float = 0.0
    skin_modulus_ratio: float = 17.6
    target_modulus_ratio: float = 17.6
    poisson_ratio: float = 0.3
    compression_mm: float = 1.2
    platens: str = "slip"
    """``slip``: frictionless platens (lateral expansion free); ``bonded``: no lateral motion at them."""
    mesh_size_mm: float = 0.8
    """Element size far from the interfaces; a quarter of it at the skin and the target boundary."""
    element: str = "P2"
    """``P2``: quadratic triangles; ``Q2``: biquadratic quadrilaterals (the independent second truth)."""

    def __post_init__(self) -> None:
        name = "Phantom2D"
        check_number(name, "width_mm", self.width_mm, 5.0, 500.0)
        check_number(name, "height_mm", self.height_mm, 5.0, 500.0)
        check_number(name, "skin_thickness_mm", self.skin_thickness_mm, 0.0, 0.3 * self.height_mm)
        check_number(name, "target_diameter_mm", self.target_diameter_mm, 0.0, 0.8 * self.height_mm)
        r = 0.5 * self.target_diameter_mm
        check_number(name, "target_depth_mm", self.target_depth_mm, self.skin_thickness_mm + r + 0.5,
                     self.height_mm - r - 0.5)
        check_number(name, "target_x_mm", self.target_x_mm, -0.5 * self.width_mm + r + 0.5, 0.5 * self.width_mm - r - 0.5)
        for f in ("skin_modulus_ratio", "target_modulus_ratio"):
            check_number(name, f, getattr(self, f), 1e-3, 1e4)
        check_number(name, "poisson_ratio", self.poisson_ratio, 0.0, 0.5, high_open=True)
        check_number(name, "compression_mm", self.compression_mm, 0.0, 0.3 * self.height_mm, low_open=True)
        check_choice(name, "platens", self.platens, PLATENS)
        check_number(name, "mesh_size_mm", self.mesh_size_mm, 0.05, 5.0)
        check_choice(name, "element", self.element, ELEMENTS)

    @property
    def target_radius_mm(self) -> float:
        return 0.5 * self.target_diameter_mm

    def modulus_at(self, z_mm: np.ndarray, x_mm: np.ndarray) -> np.ndarray:
        """The true relative modulus at points (for checks and figures)."""
        z, x = np.broadcast_arrays(np.asarray(z_mm, float), np.asarray(x_mm, float))
        return np.array([1.0, self.skin_modulus_ratio, self.target_modulus_ratio])[_material_by_region(self, z, x)]


def mesh_phantom_2d(ph: Phantom2D) -> tuple[MeshTri | MeshQuad, np.ndarray]:
    """Linear triangles or quadrilaterals (skfem, ``x`` lateral, ``y`` = depth; the element's order comes
    with the basis) and each element's index into ``MATERIALS``."""
    w, h, t, r = ph.width_mm, ph.height_mm, ph.skin_thickness_mm, ph.target_radius_mm
    quads = ph.element == "Q2"
    size = ph.mesh_size_mm * (2.0 if quads else 1.0)  # subdivision halves the quadrilaterals' size
    fine = size / 4.0
    with gmsh_model("elastography-2d", "2D elastography phantom"):
        occ = gmsh.model.occ
        body = occ.addRectangle(-0.5 * w, 0.0, 0.0, w, h)
        tools = []
        if t > 0:
            tools.append((2, occ.addRectangle(-0.5 * w, 0.0, 0.0, w, t)))
        if r > 0:
            tools.append((2, occ.addDisk(ph.target_x_mm, ph.target_depth_mm, 0.0, r, r)))
        occ.fragment([(2, body)], tools)
        occ.synchronize()
        curves = [c for _, c in gmsh.model.getEntities(1)]
        fld = gmsh.model.mesh.field
        dist = fld.add("Distance")
        fld.setNumbers(dist, "CurvesList", [c for c in curves if _interior_curve(c, ph)])
        fld.setNumber(dist, "Sampling", 400)
        thr = fld.add("Threshold")
        fld.setNumber(thr, "InField", dist)
        fld.setNumber(thr, "SizeMin", fine)
        fld.setNumber(thr, "SizeMax", size)
        fld.setNumber(thr, "DistMin", 0.3)
        fld.setNumber(thr, "DistMax", 4.0)
        fld.setAsBackgroundMesh(thr)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        gmsh.option.setNumber("Mesh.Algorithm", 8 if quads else 6)
        # Quadrilaterals: recombine (Blossom), then subdivide each into four. Set either way, since a caller's
        # own gmsh session keeps options between models.
        gmsh.option.setNumber("Mesh.RecombineAll", 1 if quads else 0)
        gmsh.option.setNumber("Mesh.SubdivisionAlgorithm", 1 if quads else 0)
        if quads:
            gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 1)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        order = np.empty(int(tags.max()) + 1, dtype=np.int64)
        order[tags.astype(np.int64)] = np.arange(tags.size)
        points = coords.reshape(-1, 3)[:, :2]
        gmsh_type, corners = (3, 4) if quads else (2, 3)
        cells, material = [], []
        for _, surf in gmsh.model.getEntities(2):
            types, _, nodes = gmsh.model.mesh.getElements(2, surf)
            if set(int(k) for k in types) != {gmsh_type}:
                raise RuntimeError(f"gmsh meshed surface {surf} with element types {list(types)}, expected only {gmsh_type}")
            cell = order[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, corners)
            cx, cz = points[cell].mean(axis=1).T
            cells.append(cell)
            material.append(_material_by_region(ph, cz, cx))
    cell = np.vstack(cells)
    x, z = points[cell, 0], points[cell, 1]
    clockwise = (x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z).sum(axis=1) < 0
    cell[clockwise] = cell[clockwise, ::-1]  # skfem wants counter-clockwise corners
    mesh = (MeshQuad if quads else MeshTri)(points.T.copy(), cell.T.copy())
    return mesh, np.concatenate(material).astype(np.int8)


def _material_by_region(ph: Phantom2D, z: np.ndarray, x: np.ndarray) -> np.ndarray:
    inside = (z - ph.target_depth_mm) ** 2 + (x - ph.target_x_mm) ** 2 < ph.target_radius_mm ** 2
    return np.where(inside, 2, np.where(z < ph.skin_thickness_mm, 1, 0))


def _interior_curve(curve: int, ph: Phantom2D) -> bool:
    """The skin/gel line and the target circle (where the size field refines), not the outer edges."""
    xmin, ymin, _, xmax, ymax, _ = gmsh.model.getBoundingBox(1, curve)
    on_outer = (abs(xmin - xmax) < 1e-9 and abs(abs(xmin) - 0.5 * ph.width_mm) < 1e-9) or \
               (abs(ymin - ymax) < 1e-9 and (abs(ymin) < 1e-9 or abs(ymin - ph.height_mm) < 1e-9))
    return not on_outer


@dataclass(frozen=True)
class ForwardSolution:
    phantom: Phantom2D
    basis: Basis
    displacement: np.ndarray
    material: np.ndarray

    def sample(self, z_mm: np.ndarray, x_mm: np.ndarray) -> dict[str, np.ndarray]:
        """Axial strain and displacements at points, from the element holding each point (exact: the
        strain is the displacement's own gradient there, no projection)."""
        shape = np.broadcast(np.asarray(z_mm), np.asarray(x_mm)).shape
        pts = np.vstack([np.broadcast_to(x_mm, shape).ravel(), np.broadcast_to(z_mm, shape).ravel()])
        cells = locate(self.basis.mesh, pts)
        u = probe_matrix(self.basis, pts, cells) @ self.displacement  # stacked: all lateral, then all axial
        n = pts.shape[1]
        strain = probe_matrix(self.basis, pts, cells, gradient=(1, 1)) @ self.displacement
        out = {"strain": strain, "u_lateral_mm": u[:n], "u_axial_mm": u[n:]}
        return {k: v.reshape(shape) for k, v in out.items()}


def locate(mesh: MeshTri | MeshQuad, pts: np.ndarray) -> np.ndarray:
    """The element holding each point (matplotlib's trapezoid-map finder: many points at once; a
    quadrilateral is searched as its two triangles)."""
    from matplotlib.tri import Triangulation

    t = mesh.t.T
    if t.shape[1] == 4:
        t = np.vstack([t[:, [0, 1, 2]], t[:, [0, 2, 3]]])
    cells = Triangulation(mesh.p[0], mesh.p[1], t).get_trifinder()(pts[0], pts[1])
    if (cells < 0).any():
        i = int(np.argmax(cells < 0))
        raise ValueError(f"point ({pts[0, i]:.3f}, {pts[1, i]:.3f}) mm lies outside the phantom")
    return np.asarray(cells, dtype=np.int64) % mesh.nelements


def probe_matrix(basis: Basis, pts: np.ndarray, cells: np.ndarray, gradient: tuple[int, int] | None = None) -> coo_matrix:
    """``basis.probes(pts)`` for points already located in ``cells`` (scikit-fem's own search is quadratic);
    with ``gradient=(i, j)`` the probe of ``d u_i / d x_j`` instead of the values."""
    local = basis.mapping.invF(pts[:, :, None], tind=cells)
    fields = [basis.elem.gbasis(basis.mapping, local, k, tind=cells)[0] for k in range(basis.Nbfun)]
    n = pts.shape[1]
    if gradient is not None:
        i, j = gradient
        phis = np.array([f.grad[i, j] for f in fields]).ravel()
        rows, cols = np.tile(np.arange(n), basis.Nbfun), basis.element_dofs[:, cells].ravel()
        return coo_matrix((phis, (rows, cols)), shape=(n, basis.N)).tocsr()
    phis = np.array([np.asarray(f) for f in fields]).ravel()
    comp = int(np.prod(basis._base_tensor_order))
    rows = np.tile(np.arange(comp * n), basis.Nbfun)
    cols = basis.element_dofs[:, np.tile(cells, comp)].ravel()
    return coo_matrix((phis, (rows, cols)), shape=(comp * n, basis.N)).tocsr()


def solve_forward(ph: Phantom2D) -> ForwardSolution:
    """Displacement of the compressed phantom (linear, plane stress, gel modulus 1)."""
    mesh, material = mesh_phantom_2d(ph)
    basis = Basis(mesh, ElementVector(ElementQuad2() if ph.element == "Q2" else ElementTriP2()))
    E = np.array([1.0, ph.skin_modulus_ratio, ph.target_modulus_ratio])[material]
    lam, mu = plane_stress_lame(E, ph.poisson_ratio)
    nqp = basis.X.shape[1]
    K = asm(plane_stress_stiffness, basis, lam=np.repeat(lam[:, None], nqp, axis=1), mu=np.repeat(mu[:, None], nqp, axis=1))
    top = basis.get_dofs(lambda p: np.isclose(p[1], 0.0))
    bottom = basis.get_dofs(lambda p: np.isclose(p[1], ph.height_mm))
    u = basis.zeros()
    u[top.all("u^2")] = ph.compression_mm  # the top platen moves down (+z): axial strain is negative
    fixed = [top.all("u^2"), bottom.all("u^2")]
    if ph.platens == "bonded":
        fixed += [top.all("u^1"), bottom.all("u^1")]
    else:  # one lateral pin at the bottom node nearest the centre removes the rigid translation
        on_bottom = np.flatnonzero(np.isclose(mesh.p[1], ph.height_mm))
        pin = on_bottom[np.argmin(np.abs(mesh.p[0, on_bottom]))]
        fixed.append(basis.nodal_dofs[0, [pin]])
    D = np.unique(np.concatenate(fixed))
    A, b, _, I = condense(K, np.zeros(basis.N), x=u, D=D)
    u[I] = solve_spd(A, b)
    return ForwardSolution(ph, basis, u, material)


def simulate_strain_image(ph: Phantom2D, pixel_spacing_mm: tuple[float, float] = (0.2, 0.2),
                          field_of_view_mm: tuple[float, float] = (30.0, 30.0), noise: float = 0.05,
                          seed: int = 0, solution: ForwardSolution | None = None,
                          noise_kind: str = "relative", pixel_samples: int = 4) -> StrainImage:
    """The axial strain image a perfect strain estimator would give, with Gaussian noise.

    A pixel holds the mean strain over its area (``pixel_samples`` x ``pixel_samples`` points of it):
    a strain estimator reports the mean over its window, and a point sample would place an interface only
    to within a pixel (a skin line between two pixel centres reads the same wherever it lies between them).
    The image starts at the skin surface (depth 0), centred laterally. ``noise`` is the standard deviation
    of independent per-pixel noise: relative to the local strain (``eps (1 + noise N(0, 1))``), or with
    ``noise_kind="additive"`` relative to the image's median strain (``eps + noise |median| N(0, 1)``,
    which in the stiff regions is many times their own strain).
    """
    check_number("simulate_strain_image", "noise", noise, 0.0, 1.0)
    check_choice("simulate_strain_image", "noise_kind", noise_kind, ("relative", "additive"))
    check_number("simulate_strain_image", "pixel_samples", pixel_samples, 1, 8, integer=True)
    dz, dx = pixel_spacing_mm
    depth, width = field_of_view_mm
    if depth > ph.height_mm or width > ph.width_mm:
        raise ValueError(f"field_of_view_mm: {field_of_view_mm} exceeds the phantom ({ph.height_mm} x {ph.width_mm} mm)")
    nz, nx = int(round(depth / dz)), int(round(width / dx))
    z = dz * (np.arange(nz) + 0.5)
    x = -0.5 * width + dx * (np.arange(nx) + 0.5)
    sol = solution or solve_forward(ph)
    sub = (np.arange(pixel_samples) + 0.5) / pixel_samples - 0.5
    Z = z[:, None, None, None] + dz * sub[None, :, None, None]
    X = x[None, None, :, None] + dx * sub[None, None, None, :]
    Z, X = np.broadcast_arrays(Z, X)
    strain = sol.sample(Z, X)["strain"].mean(axis=(1, 3))
    rng = np.random.default_rng(seed)
    if noise_kind == "relative":
        strain = strain * (1.0 + noise * rng.standard_normal(strain.shape))
    else:
        strain = strain + noise * abs(float(np.median(strain))) * rng.standard_normal(strain.shape)
    return StrainImage(strain, (dz, dx), (z[0], x[0]), source=f"simulated: {ph.to_json()}")
