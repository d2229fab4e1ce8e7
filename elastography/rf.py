"""RF frames -> axial displacement -> axial strain: coarse-to-fine cross-correlation and least-squares strain.

As in the paper's refs 15 and 17 (Lopata et al. 2009): per RF line, a coarse pass correlates long windows
over a wide search range to find the integer-sample shift without peak hopping; a fine pass correlates
short, overlapping windows over a few samples around the coarse estimate, and the peak of the normalised
cross-correlation is located between samples (cosine fit, exact for a band-pass RF signal, or the
parabola). Strain is the slope of a least-squares line through the displacements over a kernel along
depth (a first-order Savitzky-Golay derivative, :func:`scipy.signal.savgol_filter`).

``simulate_rf`` makes the test data: random scatterers, a 7.5 MHz Gaussian-modulated pulse, 39 MHz
sampling, a Gaussian lateral beam, and a second frame whose scatterers are moved by a known field.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.signal import savgol_filter

from elastography.images import ImageError, StrainImage, save_npz
from fem.params import Record
from fem.validation import check_choice, check_number

SOUND_SPEED_M_S = 1540.0
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RFFrames:
    """Two RF frames ``(2, samples, lines)``: pre- and post-compression."""

    rf: np.ndarray
    sampling_mhz: float
    line_pitch_mm: float
    sound_speed_m_s: float = SOUND_SPEED_M_S
    start_depth_mm: float = 0.0
    """Depth of sample 0."""

    def __post_init__(self) -> None:
        a = np.asarray(self.rf, dtype=float)
        if a.ndim != 3 or a.shape[0] != 2:
            raise ImageError(f"RFFrames.rf: got shape {a.shape}; expected (2, samples, lines): a pre- and a post-compression frame")
        if a.shape[1] < 64 or a.shape[2] < 3:
            raise ImageError(f"RFFrames.rf: {a.shape[1]} samples x {a.shape[2]} lines is too small (at least 64 x 3)")
        if not np.isfinite(a).all():
            raise ImageError("RFFrames.rf: contains NaN or inf")
        object.__setattr__(self, "rf", a)
        check_number("RFFrames", "sampling_mhz", self.sampling_mhz, 1.0, 1000.0)
        check_number("RFFrames", "line_pitch_mm", self.line_pitch_mm, 1e-3, 10.0)
        check_number("RFFrames", "sound_speed_m_s", self.sound_speed_m_s, 500.0, 3000.0)

    @property
    def sample_mm(self) -> float:
        """Depth per sample: ``c / (2 fs)`` (the echo travels there and back)."""
        return 1e3 * self.sound_speed_m_s / (2.0 * 1e6 * self.sampling_mhz)

    def save(self, path: str | os.PathLike[str]) -> Path:
        return save_npz(path, rf=self.rf, sampling_mhz=self.sampling_mhz, line_pitch_mm=self.line_pitch_mm,
                        sound_speed_m_s=self.sound_speed_m_s, start_depth_mm=self.start_depth_mm)


def read_rf(path: str | os.PathLike[str], sampling_mhz: float | None = None, line_pitch_mm: float | None = None,
            sound_speed_m_s: float | None = None) -> RFFrames:
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"{p}: no such file")
    if p.suffix.lower() != ".npz":
        raise ImageError(f"{p}: RF data are read from .npz (arrays 'rf', 'sampling_mhz', 'line_pitch_mm'); got {p.suffix!r}")
    with np.load(p, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if "rf" not in data:
        raise ImageError(f"{p}: no array 'rf'; found {sorted(data)}")

    def value(name: str, given: float | None, default: float | None = None) -> float:
        if given is not None:
            return float(given)
        if name in data:
            if np.size(data[name]) != 1:
                raise ImageError(f"{p}: '{name}' holds {np.size(data[name])} values; expected one number")
            return float(np.asarray(data[name]).ravel()[0])
        if default is None:
            raise ImageError(f"{p}: no '{name}' in the file; give it (--{name.replace('_', '-')})")
        return default

    return RFFrames(data["rf"], value("sampling_mhz", sampling_mhz), value("line_pitch_mm", line_pitch_mm),
                    value("sound_speed_m_s", sound_speed_m_s, SOUND_SPEED_M_S),
                    float(data.get("start_depth_mm", 0.0)))


@dataclass(frozen=True)
class RFConfig(Record):
    record_schema: ClassVar[int] = 1

    coarse_window_mm: float = 4.0
    coarse_search_mm: float = 1.5
    """Largest shift the coarse pass looks for, either way."""
    window_mm: float = 1.0
    overlap: float = 0.75
    fine_search_samples: int = 3
    subsample: str = "cosine"
    strain_kernel_mm: float = 2.0

    def __post_init__(self) -> None:
        n = "RFConfig"
        check_number(n, "coarse_window_mm", self.coarse_window_mm, 0.1, 50.0)
        check_number(n, "coarse_search_mm", self.coarse_search_mm, 0.01, 20.0)
        check_number(n, "window_mm", self.window_mm, 0.05, 20.0)
        check_number(n, "overlap", self.overlap, 0.0, 0.95)
        check_number(n, "fine_search_samples", self.fine_search_samples, 1, 50, integer=True)
        check_choice(n, "subsample", self.subsample, ("cosine", "parabolic"))
        check_number(n, "strain_kernel_mm", self.strain_kernel_mm, 0.1, 50.0)


def subsample_peak(c: np.ndarray, kind: str = "cosine") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Integer peak index, its fractional offset in ``[-0.5, 0.5]``, and whether the peak lay on the edge of
    the lags (then the fit is around the nearest interior lag and the estimate is not to be trusted)."""
    peak = np.argmax(c, axis=1)
    edge = (peak == 0) | (peak == c.shape[1] - 1)
    k = np.clip(peak, 1, c.shape[1] - 2)
    rows = np.arange(c.shape[0])
    cm, c0, cp = c[rows, k - 1], c[rows, k], c[rows, k + 1]
    if kind == "cosine":
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.arccos(np.clip((cm + cp) / (2 * c0), -1.0, 1.0))
            frac = np.arctan((cp - cm) / (2 * c0 * np.sin(w))) / w
        frac = np.where(np.isfinite(frac), frac, 0.0)
    else:
        den = cm - 2 * c0 + cp
        frac = np.where(den < 0, 0.5 * (cm - cp) / np.where(den == 0, 1, den), 0.0)
    return k, np.clip(frac, -0.5, 0.5), edge


@dataclass(frozen=True)
class AxialDisplacement:
    displacement_mm: np.ndarray
    """(windows, lines): axial displacement (positive: away from the transducer, deeper)."""
    correlation: np.ndarray
    """Peak correlation per window; NaN where the fine peak lay on its search's edge (coarse estimate used)."""
    depth_mm: np.ndarray
    """Depth of each window's centre in the pre-compression frame."""
    lateral_mm: np.ndarray


def estimate_displacement(frames: RFFrames, cfg: RFConfig | None = None) -> AxialDisplacement:
    """Coarse-to-fine axial displacement per RF line (see the module docstring)."""
    cfg = cfg or RFConfig()
    dz = frames.sample_mm
    pre, post = frames.rf[0], frames.rf[1]
    n_samples, n_lines = pre.shape
    win = max(8, int(round(cfg.window_mm / dz)))
    step = max(1, int(round(win * (1.0 - cfg.overlap))))
    cwin = max(win, int(round(cfg.coarse_window_mm / dz)))
    search = max(1, int(round(cfg.coarse_search_mm / dz)))
    if cwin + 2 * search >= n_samples:
        raise ImageError(f"RF lines of {n_samples} samples are too short for a coarse window of {cwin} and a search of "
                         f"+/-{search} samples; shorten coarse_window_mm or coarse_search_mm")
    starts = np.arange(search, n_samples - win - search, step)
    centres = starts + 0.5 * (win - 1)
    cstarts = np.arange(search, n_samples - cwin - search, max(1, cwin // 4))
    ccentres = cstarts + 0.5 * (cwin - 1)
    coarse_lags = np.arange(-search, search + 1)
    fine = np.arange(-cfg.fine_search_samples, cfg.fine_search_samples + 1)
    disp = np.empty((starts.size, n_lines))
    corr = np.empty_like(disp)
    for j in range(n_lines):
        c = _ncc(pre[:, j], post[:, j], cstarts, cwin, np.broadcast_to(coarse_lags, (cstarts.size, coarse_lags.size)))
        k, frac, _ = subsample_peak(c, cfg.subsample)
        coarse = coarse_lags[k] + frac
        guess = np.rint(np.interp(centres, ccentres, coarse)).astype(int)
        lags = guess[:, None] + fine[None, :]
        c = _ncc(pre[:, j], post[:, j], starts, win, lags)
        k, frac, edge = subsample_peak(c, cfg.subsample)
        rows = np.arange(starts.size)
        disp[:, j] = (lags[rows, k] + frac) * dz
        corr[:, j] = c[rows, k]
        # A fine peak on the edge of its few lags: the coarse estimate was off by more than the fine search;
        # fall back to the (sub-sample) coarse estimate there and flag it by a NaN correlation.
        disp[edge, j] = np.interp(centres[edge], ccentres, coarse) * dz
        corr[edge, j] = np.nan
    depth = frames.start_depth_mm + centres * dz
    lateral = frames.line_pitch_mm * (np.arange(n_lines) - 0.5 * (n_lines - 1))
    return AxialDisplacement(disp, corr, depth, lateral)


def _ncc(ref: np.ndarray, post: np.ndarray, starts: np.ndarray, win: int, lags: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation of ``ref[s:s+win]`` with ``post[s+lag:s+lag+win]`` for each window's
    own lags (``lags``: (windows, n_lags)); -1 where the shifted window leaves the line."""
    a = np.stack([ref[s:s + win] for s in starts])
    a = a - a.mean(axis=1, keepdims=True)
    idx = starts[:, None] + lags
    n = post.size
    valid = (idx >= 0) & (idx + win <= n)
    b = sliding_window_view(post, win)[np.clip(idx, 0, n - win)]
    b = b - b.mean(axis=2, keepdims=True)
    num = np.einsum("wk,wlk->wl", a, b)
    den = np.sqrt((a * a).sum(axis=1))[:, None] * np.sqrt((b * b).sum(axis=2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(valid & (den > 0), num / den, -1.0)


def least_squares_strain(disp: AxialDisplacement, kernel_mm: float) -> np.ndarray:
    """The slope of a least-squares line through ``kernel_mm`` of displacements, per line (axial strain)."""
    step = float(np.median(np.diff(disp.depth_mm)))
    n = max(3, int(round(kernel_mm / step)) | 1)  # odd
    if n > disp.displacement_mm.shape[0]:
        raise ImageError(f"strain kernel of {kernel_mm} mm ({n} windows) is longer than the {disp.displacement_mm.shape[0]} windows")
    return savgol_filter(disp.displacement_mm, n, polyorder=1, deriv=1, delta=step, axis=0, mode="interp")


def strain_image_from_rf(frames: RFFrames, cfg: RFConfig | None = None) -> StrainImage:
    """RF frames -> the axial strain image (compression negative)."""
    cfg = cfg or RFConfig()
    d = estimate_displacement(frames, cfg)
    flagged = float(np.mean(np.isnan(d.correlation)))
    if flagged > 0.01:
        logger.warning("RF: %.1f %% of the windows fell back to the coarse estimate (fine peak on its search's "
                       "edge); widen fine_search_samples", 100 * flagged)
    strain = least_squares_strain(d, cfg.strain_kernel_mm)
    spacing = (float(np.median(np.diff(d.depth_mm))), frames.line_pitch_mm)
    return StrainImage(strain, spacing, (float(d.depth_mm[0]), float(d.lateral_mm[0])), source="rf")


# --- synthetic RF -----------------------------------------------------------------------------------------

def simulate_rf(displacement: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
                depth_mm: tuple[float, float] = (2.0, 30.0), n_lines: int = 64, line_pitch_mm: float = 0.2,
                centre_mhz: float = 7.5, sampling_mhz: float = 39.0, bandwidth: float = 0.6,
                beam_sigma_mm: float = 0.3, scatterers_per_mm2: float = 40.0, seed: int = 0) -> RFFrames:
    """Two RF frames of random scatterers; the second after moving them by ``displacement(z, x) -> (uz, ux)``."""
    rng = np.random.default_rng(seed)
    c = SOUND_SPEED_M_S
    dz = 1e3 * c / (2e6 * sampling_mhz)
    z0, z1 = depth_mm
    width = n_lines * line_pitch_mm
    margin = 1.0
    n = int(scatterers_per_mm2 * (z1 - z0 + 2 * margin) * (width + 6 * beam_sigma_mm))
    zs = rng.uniform(z0 - margin, z1 + margin, n)
    xs = rng.uniform(-0.5 * width - 3 * beam_sigma_mm, 0.5 * width + 3 * beam_sigma_mm, n)
    amp = rng.standard_normal(n)
    uz, ux = displacement(zs, xs)
    n_samples = int(round((z1 - z0) / dz))
    lines = line_pitch_mm * (np.arange(n_lines) - 0.5 * (n_lines - 1))
    sigma_f = bandwidth * centre_mhz / (2.0 * math.sqrt(2.0 * math.log(2.0)))  # -6 dB bandwidth
    sigma_z = (1.0 / (2.0 * math.pi * sigma_f)) * 1e-6 * c * 1e3 / 2.0  # pulse envelope sigma, in depth (mm)
    k0 = 2.0 * math.pi * centre_mhz * 1e6 * 2.0 / (c * 1e3)  # rad per mm of depth (two-way)
    half = int(math.ceil(4 * sigma_z / dz))
    rf = np.zeros((2, n_samples, n_lines))
    for f, (z, x) in enumerate(((zs, xs), (zs + uz, xs + ux))):
        for j, xl in enumerate(lines):
            sel = np.abs(x - xl) < 3 * beam_sigma_mm
            zj, aj = z[sel], amp[sel] * np.exp(-0.5 * ((x[sel] - xl) / beam_sigma_mm) ** 2)
            pos = (zj - z0) / dz
            base = np.floor(pos).astype(int)
            offs = np.arange(-half, half + 1)
            idx = base[:, None] + offs[None, :]
            dist = (idx - pos[:, None]) * dz
            val = aj[:, None] * np.exp(-0.5 * (dist / sigma_z) ** 2) * np.cos(k0 * dist)
            ok = (idx >= 0) & (idx < n_samples)
            rf[f, :, j] = np.bincount(idx[ok], weights=val[ok], minlength=n_samples)
    return RFFrames(rf, sampling_mhz, line_pitch_mm, c, z0)
