"""Target tracking in B-mode sequences by digital image correlation (the paper's section II-D).

Around each of N points on the target's boundary, a template of 15 x 15 pixels in frame k is searched for
in a 30 x 30 pixel region of frame k + dk (dk = 2) by normalised cross-correlation; the peak is located
between pixels by a parabola through it and its neighbours along each axis (or, optionally, a Gaussian:
a parabola through the log of the correlation). The point moves on by that displacement and the next
pair of frames is correlated. (By default the templates stay those of the first frame until the speckle
decorrelates: see ``TrackingConfig.reference``.) The target's displacement is the mean over the points; the paper reports
``U = sqrt(u^2 + v^2)``.

``simulate_bmode`` makes the test data: fully developed speckle (complex Gaussian scatterers through a
Gaussian point-spread function) with a darker target, moved by a known sub-pixel translation per frame
(a Fourier shift of the complex field, exact for the band-limited image).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage

from elastography.images import FrameStack, ImageError
from fem.params import Record
from fem.validation import check_choice, check_number

INDENTATION_AXES = ("lateral", "axial")


@dataclass(frozen=True)
class TrackingConfig(Record):
    record_schema: ClassVar[int] = 1

    template_px: int = 15
    search_px: int = 30
    frame_step: int = 2
    subpixel: str = "parabolic"
    reference: str = "first"
    """``first``: templates from the first frame, renewed only when the peak correlation falls below
    ``min_correlation``; ``previous``: each template from frame k - dk, as the paper describes it. Each
    estimate's sub-pixel error is biased towards whole pixels, and with ``previous`` the biases of the
    ~64 steps of a 4 s recording add up: on synthetic speckle moved 0.59 mm, ``previous`` is up to 0.056-0.080 mm
    off and ``first`` within 0.0095 mm (``scripts/verify_elastography.py``)."""
    min_correlation: float = 0.8
    indentation_axis: str = "lateral"
    """Which image axis the indentor moves along: ``lateral`` in the paper's set-up (horizontal indentor,
    transducer on top). It maps the image displacements to the measurement file's ``v`` (along the
    indentation) and ``u`` (across it, in the image plane)."""

    def __post_init__(self) -> None:
        n = "TrackingConfig"
        check_number(n, "template_px", self.template_px, 3, 201, integer=True)
        check_number(n, "search_px", self.search_px, self.template_px + 2, 401, integer=True)
        check_number(n, "frame_step", self.frame_step, 1, 100, integer=True)
        check_choice(n, "subpixel", self.subpixel, ("parabolic", "gaussian"))
        check_choice(n, "reference", self.reference, ("previous", "first"))
        check_number(n, "min_correlation", self.min_correlation, -1.0, 1.0)
        check_choice(n, "indentation_axis", self.indentation_axis, INDENTATION_AXES)


@dataclass(frozen=True)
class Track:
    times_s: np.ndarray
    points_mm: np.ndarray
    """(n_points, 2): the starting positions, (depth, lateral)."""
    displacement_mm: np.ndarray
    """(n_times, n_points, 2): axial (depth) and lateral displacement of each point since the first frame."""
    correlation: np.ndarray
    """(n_times - 1, n_points): the peak correlation of each step."""
    config: TrackingConfig

    @property
    def mean_mm(self) -> np.ndarray:
        """(n_times, 2): the mean over the points (axial, lateral)."""
        return self.displacement_mm.mean(axis=1)

    def components(self) -> dict[str, np.ndarray]:
        """``u`` (across the indentation, in plane), ``v`` (along it) and ``U = sqrt(u^2 + v^2)``, in mm."""
        axial, lateral = self.mean_mm.T
        v, u = (lateral, axial) if self.config.indentation_axis == "lateral" else (axial, lateral)
        return {"u": u, "v": v, "U": np.hypot(u, v)}


def _peak_offset(cm: float, c0: float, cp: float, kind: str) -> float:
    if kind == "gaussian":
        if min(cm, c0, cp) <= 0:
            kind = "parabolic"
        else:
            cm, c0, cp = math.log(cm), math.log(c0), math.log(cp)
    den = cm - 2.0 * c0 + cp
    return 0.0 if den >= 0 else float(np.clip(0.5 * (cm - cp) / den, -0.5, 0.5))


def match(template: np.ndarray, region: np.ndarray, kind: str = "parabolic") -> tuple[float, float, float, bool]:
    """Offset (rows, cols) of ``template`` inside ``region`` at the NCC peak, sub-pixel; the peak value; and
    whether the peak lies on the edge of the offsets searched (then the motion may exceed the search)."""
    t = template - template.mean()
    tn = math.sqrt(float((t * t).sum()))
    if tn == 0:
        raise ImageError("a tracking template is uniform (no speckle to correlate); move the point or enlarge the template")
    win = sliding_window_view(region, template.shape)
    w = win - win.mean(axis=(2, 3), keepdims=True)
    num = np.einsum("ijkl,kl->ij", w, t)
    den = np.sqrt((w * w).sum(axis=(2, 3))) * tn
    c = np.where(den > 0, num / np.where(den > 0, den, 1.0), -1.0)
    i, j = np.unravel_index(int(np.argmax(c)), c.shape)
    edge = i in (0, c.shape[0] - 1) or j in (0, c.shape[1] - 1)
    di = _peak_offset(c[i - 1, j], c[i, j], c[i + 1, j], kind) if 0 < i < c.shape[0] - 1 else 0.0
    dj = _peak_offset(c[i, j - 1], c[i, j], c[i, j + 1], kind) if 0 < j < c.shape[1] - 1 else 0.0
    return i + di, j + dj, float(c[i, j]), edge


def circle_points(centre_mm: Sequence[float], radius_mm: float, n: int) -> np.ndarray:
    a = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([centre_mm[0] + radius_mm * np.sin(a), centre_mm[1] + radius_mm * np.cos(a)])


def track_target(stack: FrameStack, cfg: TrackingConfig | None = None, points_mm: Sequence[Sequence[float]] | None = None,
                 centre_mm: Sequence[float] | None = None, radius_mm: float | None = None, n_points: int = 8) -> Track:
    """Track points (given, or ``n_points`` on a circle) through the sequence by DIC."""
    cfg = cfg or TrackingConfig()
    if points_mm is None:
        if centre_mm is None or radius_mm is None:
            raise ImageError("tracking needs the points: give them (--point DEPTH,LATERAL) or a circle "
                             "(--centre DEPTH LATERAL --radius MM)")
        points_mm = circle_points(centre_mm, radius_mm, n_points)
    pts = np.asarray(points_mm, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ImageError(f"points: got shape {pts.shape}; expected (n, 2) of (depth_mm, lateral_mm)")
    spacing = np.array(stack.pixel_spacing_mm)
    origin = np.array(stack.origin_mm)
    frames = stack.frames
    _, rows, cols = frames.shape
    half_t, half_s = cfg.template_px // 2, cfg.search_px // 2
    pos = (pts - origin) / spacing  # pixel coordinates (row, col)
    margin = half_s + 1
    for p, q in zip(pos, pts):
        if not (margin <= p[0] < rows - margin and margin <= p[1] < cols - margin):
            raise ImageError(f"point {tuple(q)} mm is within {margin} px of the image edge (or outside it): the "
                             f"{cfg.search_px} px search region does not fit")
    ref_frame = np.zeros(len(pos), dtype=int)  # per point: the frame its template comes from
    ref_pos = pos.copy()  # and the point's position in that frame
    current = pos.copy()
    out = [np.zeros_like(pos)]
    corr = []
    for k in range(cfg.frame_step, frames.shape[0], cfg.frame_step):
        step_corr = []
        for i in range(len(pos)):
            if cfg.reference == "previous":
                ref_frame[i], ref_pos[i] = k - cfg.frame_step, current[i]
            r, c = (int(round(v)) for v in ref_pos[i])
            pr, pc = (int(round(v)) for v in current[i])
            if not (half_s <= pr < rows - half_s - 1 and half_s <= pc < cols - half_s - 1):
                raise ImageError(f"point {i} left the image at frame {k} (pixel {pr}, {pc})")
            tpl = frames[ref_frame[i]][r - half_t:r + half_t + 1, c - half_t:c + half_t + 1]
            reg = frames[k][pr - half_s:pr + half_s + 1, pc - half_s:pc + half_s + 1]  # centred: +/- (half_s - half_t)
            di, dj, peak, edge = match(tpl, reg, cfg.subpixel)
            if edge:
                raise ImageError(f"point {i}: the best match between frames {ref_frame[i]} and {k} lies on the edge of the "
                                 f"{cfg.search_px} px search (motion beyond +/-{half_s - half_t} px, or lost speckle; "
                                 f"peak correlation {peak:.2f}); use a smaller frame_step or a larger search_px")
            # The template's content moved from its corner (r - half_t, c - half_t) to the region's corner + (di, dj).
            moved = np.array([pr - half_s + di - (r - half_t), pc - half_s + dj - (c - half_t)])
            current[i] = ref_pos[i] + moved
            if cfg.reference == "first" and peak < cfg.min_correlation:  # decorrelated: renew the template
                ref_frame[i], ref_pos[i] = k, current[i]
            step_corr.append(peak)
        out.append((current - pos) * spacing)
        corr.append(step_corr)
    times = stack.frame_time_s * cfg.frame_step * np.arange(len(out))
    return Track(times, pts, np.array(out), np.array(corr), cfg)


def tracking_measurements(track: Track, *, condition: str, geometry: str, support: str, indentation_mm: float,
                          repeat: int = 1, indentation_speed_mm_s: float | None = None):  # noqa: ANN201 - DataFrame
    """The track as rows of a measurement file (``validation.measurements``), one per time."""
    import pandas as pd

    comp = track.components()
    data = {
        "condition": condition, "geometry": geometry, "support": support, "indentation_mm": float(indentation_mm),
        "repeat": int(repeat), "target_motion_mm": comp["U"], "motion_kind": "inplane",
        "target_u_mm": comp["u"], "target_v_mm": comp["v"], "time_s": track.times_s,
    }
    if indentation_speed_mm_s is not None:
        data["indentation_speed_mm_s"] = float(indentation_speed_mm_s)
    return pd.DataFrame(data)


# --- synthetic B-mode ---------------------------------------------------------------------------------

def simulate_bmode(shifts_px: np.ndarray, shape: tuple[int, int] = (160, 160), psf_sigma_px: tuple[float, float] = (1.0, 1.6),
                   target: tuple[float, float, float] | None = (80.0, 80.0, 40.0), target_contrast: float = 0.4,
                   seed: int = 0) -> np.ndarray:
    """Frames ``(n, rows, cols)`` of speckle translated by ``shifts_px[k] = (rows, cols)`` in frame ``k``."""
    rng = np.random.default_rng(seed)
    field = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    if target is not None:
        r0, c0, rad = target
        rr, cc = np.mgrid[: shape[0], : shape[1]]
        field = field * np.where((rr - r0) ** 2 + (cc - c0) ** 2 < rad ** 2, target_contrast, 1.0)
    spectrum = ndimage.fourier_gaussian(np.fft.fft2(field), sigma=psf_sigma_px)
    frames = []
    for s in np.asarray(shifts_px, dtype=float):
        moved = np.fft.ifft2(ndimage.fourier_shift(spectrum, shift=tuple(s)))
        frames.append(np.abs(moved))
    return np.array(frames)
