"""Image records and readers: axial strain images and B-mode frame stacks, each with its pixel spacing.

Rows run along the ultrasound beam (axial, depth increasing downwards), columns across it (lateral).
Pixel spacing is ``(axial_mm, lateral_mm)``; there is no default, because a wrong spacing silently scales
every length the toolkit reports. Readers accept NumPy ``.npy``/``.npz``, CSV and DICOM (pydicom):

- ``.npz``: the array under ``strain`` (or ``frames``), spacing under ``pixel_spacing_mm``, optional
  ``origin_mm`` (depth and lateral position of the first pixel's centre) and ``frame_time_s``.

A strain image without an origin is taken to start at the skin surface (the compressor's face: the top
edge of its first row at depth 0) and to be centred laterally (lateral 0 in the middle). A B-mode stack
without one has pixel (0, 0)'s centre at (0, 0).
- ``.npy`` and ``.csv``: the array only; the spacing comes from the caller (``--pixel-spacing``), or for CSV
  from a first line ``# pixel_spacing_mm: 0.2, 0.2``.
- DICOM: ``PixelSpacing`` (0028,0030), else the ultrasound region calibration (``PhysicalDeltaY/X``, cm);
  the modality LUT (rescale slope and intercept) is applied; multi-frame files give a frame stack with
  ``FrameTime`` (0018,1063, ms).

>>> img = StrainImage(np.full((4, 5), -0.02), (0.25, 0.25))
>>> img.extent_mm
(1.0, 1.25)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fem.io import atomic_write_bytes

SPACING_RANGE_MM = (1e-4, 10.0)


def save_npz(path: str | os.PathLike[str], **arrays: object) -> Path:
    """``np.savez`` written atomically (a reader never sees half a file)."""
    import io

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buf.getvalue())


class ImageError(ValueError):
    """An image or its metadata is unusable; the message names the file or field and what was expected."""


def check_spacing(spacing: object, what: str = "pixel_spacing_mm") -> tuple[float, float]:
    try:
        values = tuple(float(v) for v in np.asarray(spacing, dtype=float).ravel())
    except (TypeError, ValueError):
        raise ImageError(f"{what}: got {spacing!r}; expected two numbers (axial_mm, lateral_mm)") from None
    if len(values) != 2:
        raise ImageError(f"{what}: got {len(values)} value(s) {values}; expected two (axial_mm, lateral_mm)")
    lo, hi = SPACING_RANGE_MM
    for name, v in zip(("axial", "lateral"), values):
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ImageError(f"{what}: {name} spacing {v!r} mm outside [{lo}, {hi}] mm")
    return values


def check_origin(origin: object, what: str) -> tuple[float, float]:
    try:
        values = tuple(float(v) for v in np.asarray(origin, dtype=float).ravel())
    except (TypeError, ValueError):
        values = ()
    if len(values) != 2 or not all(map(math.isfinite, values)):
        raise ImageError(f"{what}: got {origin!r}; expected two finite numbers (depth_mm, lateral_mm)")
    return values  # type: ignore[return-value]


def _check_finite(what: str, array: np.ndarray) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ImageError(f"{what}: {int(bad.sum())} non-finite value(s) (NaN or inf), the first at index {idx}; "
                         "mask or fill them before the reconstruction")


@dataclass(frozen=True)
class StrainImage:
    """An axial strain image: compression negative, as ultrasound elastography reports it (the paper's -0.22)."""

    strain: np.ndarray
    pixel_spacing_mm: tuple[float, float]
    origin_mm: tuple[float, float] | None = None
    """Depth below the skin surface and lateral position of pixel (0, 0)'s centre; ``None``: the top edge
    at depth 0 and lateral 0 in the image's middle."""
    source: str = ""

    def __post_init__(self) -> None:
        a = np.asarray(self.strain, dtype=float)
        if a.ndim != 2:
            raise ImageError(f"StrainImage.strain: got an array of shape {a.shape}; expected 2D (rows axial, columns lateral)")
        if min(a.shape) < 4:
            raise ImageError(f"StrainImage.strain: shape {a.shape} is too small; at least 4 x 4 pixels")
        _check_finite("StrainImage.strain", a)
        object.__setattr__(self, "strain", a)
        spacing = check_spacing(self.pixel_spacing_mm, "StrainImage.pixel_spacing_mm")
        object.__setattr__(self, "pixel_spacing_mm", spacing)
        if self.origin_mm is None:
            object.__setattr__(self, "origin_mm", (0.5 * spacing[0], -0.5 * (a.shape[1] - 1) * spacing[1]))
        object.__setattr__(self, "origin_mm", check_origin(self.origin_mm, "StrainImage.origin_mm"))

    @property
    def shape(self) -> tuple[int, int]:
        return self.strain.shape  # type: ignore[return-value]

    @property
    def extent_mm(self) -> tuple[float, float]:
        """Axial and lateral size covered by the pixels (``shape * spacing``)."""
        return tuple(n * d for n, d in zip(self.shape, self.pixel_spacing_mm))  # type: ignore[return-value]

    def axes_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Depth of each row's and lateral position of each column's pixel centre."""
        (dz, dx), (z0, x0) = self.pixel_spacing_mm, self.origin_mm
        return z0 + dz * np.arange(self.shape[0]), x0 + dx * np.arange(self.shape[1])

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an ``.npz`` that :func:`read_strain_image` reads back (atomically)."""
        return save_npz(path, strain=self.strain, pixel_spacing_mm=self.pixel_spacing_mm, origin_mm=self.origin_mm)


@dataclass(frozen=True)
class FrameStack:
    """B-mode frames ``(n_frames, rows, cols)`` with pixel spacing and the time between frames."""

    frames: np.ndarray
    pixel_spacing_mm: tuple[float, float]
    frame_time_s: float
    source: str = ""
    origin_mm: tuple[float, float] = field(default=(0.0, 0.0))

    def __post_init__(self) -> None:
        a = np.asarray(self.frames, dtype=float)
        if a.ndim != 3:
            raise ImageError(f"FrameStack.frames: got an array of shape {a.shape}; expected (n_frames, rows, columns)")
        if a.shape[0] < 2:
            raise ImageError(f"FrameStack.frames: {a.shape[0]} frame(s); tracking needs at least 2")
        _check_finite("FrameStack.frames", a)
        object.__setattr__(self, "frames", a)
        object.__setattr__(self, "pixel_spacing_mm", check_spacing(self.pixel_spacing_mm, "FrameStack.pixel_spacing_mm"))
        if not (isinstance(self.frame_time_s, (int, float)) and math.isfinite(self.frame_time_s) and self.frame_time_s > 0):
            raise ImageError(f"FrameStack.frame_time_s: got {self.frame_time_s!r}; expected a positive number of seconds")
        object.__setattr__(self, "origin_mm", check_origin(self.origin_mm, "FrameStack.origin_mm"))

    def save(self, path: str | os.PathLike[str]) -> Path:
        return save_npz(path, frames=self.frames, pixel_spacing_mm=self.pixel_spacing_mm,
                        frame_time_s=self.frame_time_s, origin_mm=self.origin_mm)


# --- readers ---------------------------------------------------------------------------------------------

def _suffix(path: Path) -> str:
    return path.suffix.lower()


def _read_csv(path: Path, data: bytes | None = None) -> tuple[np.ndarray, tuple[float, float] | None]:
    import io

    spacing = None
    if data is not None:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise ImageError(f"{path}: not a UTF-8 text (CSV) file") from None
        opened = lambda: io.StringIO(text)  # noqa: E731
    else:
        opened = lambda: open(path, encoding="utf-8")  # noqa: E731
    with opened() as fh:
        first = fh.readline()
    if first.startswith("#") and "pixel_spacing_mm" in first:
        spacing = check_spacing(first.split(":", 1)[-1].replace("=", " ").replace(",", " ").split(),
                                f"{path}: pixel_spacing_mm")
    try:
        with opened() as fh:
            array = np.loadtxt(fh, delimiter=",", comments="#", ndmin=2)
    except ValueError as exc:
        raise ImageError(f"{path}: not a numeric CSV grid ({exc})") from None
    return array, spacing


def _dicom_spacing(ds: object, path: Path) -> tuple[float, float] | None:
    if "PixelSpacing" in ds:  # row spacing (between rows, i.e. axial), column spacing, in mm
        return check_spacing(np.ravel(np.asarray(ds.PixelSpacing, dtype=object)).tolist(), f"{path}: PixelSpacing")
    regions = getattr(ds, "SequenceOfUltrasoundRegions", None)
    if regions:
        r = regions[0]
        if "PhysicalDeltaX" in r and "PhysicalDeltaY" in r and getattr(r, "PhysicalUnitsXDirection", 3) == 3:
            try:
                spacing = [10.0 * float(r.PhysicalDeltaY), 10.0 * float(r.PhysicalDeltaX)]
            except (TypeError, ValueError):
                raise ImageError(f"{path}: PhysicalDeltaY/X: got {r.get('PhysicalDeltaY')!r}, {r.get('PhysicalDeltaX')!r}; "
                                 "expected two numbers (cm)") from None
            return check_spacing(spacing, f"{path}: PhysicalDeltaY/X")
    return None


def _read_dicom(path: Path, data: bytes | None = None) -> tuple[np.ndarray, tuple[float, float] | None, float | None]:
    """The pixels (modality LUT applied), spacing and frame time; nothing else of the header leaves here, so no
    patient field (name, ID, birth date) reaches a record, a message or a log."""
    import io

    import pydicom
    from pydicom.errors import InvalidDicomError
    from pydicom.pixels import apply_modality_lut

    try:
        ds = pydicom.dcmread(io.BytesIO(data) if data is not None else path)
    except (InvalidDicomError, OSError, EOFError) as exc:
        raise ImageError(f"{path}: not a readable DICOM file ({exc})") from None
    if "PixelData" not in ds:
        raise ImageError(f"{path}: the DICOM file has no pixel data (PixelData, 7FE0,0010)")
    from fem.io import MAX_ARRAY_BYTES

    try:
        claimed = int(ds.Rows) * int(ds.Columns) * int(getattr(ds, "NumberOfFrames", 1) or 1) \
            * int(getattr(ds, "SamplesPerPixel", 1) or 1) * 8  # decoded to float64 below
    except (AttributeError, TypeError, ValueError):
        raise ImageError(f"{path}: the DICOM file lacks a valid Rows/Columns") from None
    if claimed > MAX_ARRAY_BYTES:
        raise ImageError(f"{path}: the DICOM header claims {ds.Rows} x {ds.Columns} pixels in "
                         f"{getattr(ds, 'NumberOfFrames', 1)} frame(s) ({claimed / 1024**3:.1f} GiB decoded); "
                         f"at most {MAX_ARRAY_BYTES / 1024**3:.1f} GiB is read")
    try:
        array = apply_modality_lut(ds.pixel_array, ds).astype(float)
    except Exception as exc:  # pydicom raises several types for unsupported transfer syntaxes
        raise ImageError(f"{path}: cannot decode the DICOM pixel data ({exc})") from None
    frame_time = float(ds.FrameTime) / 1000.0 if "FrameTime" in ds else None
    return array, _dicom_spacing(ds, path), frame_time


@dataclass(frozen=True)
class Upload:
    """An image held in memory (an upload to the HTTP API): its bytes, its format as a file suffix, and the label
    that stands for it in messages and records. It is never written to disk, and its file name is not kept."""

    data: bytes
    suffix: str
    label: str = "uploaded image"

    def __post_init__(self) -> None:
        suffix = self.suffix.lower() if self.suffix.startswith(".") else f".{self.suffix.lower()}"
        if suffix not in FORMATS:
            raise ImageError(f"{self.label}: unknown image format {self.suffix!r}; expected one of {', '.join(FORMATS)}")
        object.__setattr__(self, "suffix", suffix)


UPLOAD_ARRAY_BYTES = 256 * 1024**2
"""Most bytes the arrays of one uploaded ``.npz``/``.npy`` may decode to (a compressed archive can claim far more
than it weighs)."""
FORMATS = (".npz", ".npy", ".csv", ".dcm", ".dicom")
"""Suffixes of the image formats read (a DICOM file may also come without one)."""


def _load(path: str | os.PathLike[str] | Upload) -> tuple[dict[str, np.ndarray], Path]:
    if isinstance(path, Upload):
        p, data, suffix = Path(path.label), path.data, path.suffix
    else:
        p, data = Path(path), None
        if not p.is_file():
            raise ImageError(f"{p}: no such file")
        suffix = _suffix(p)
    if suffix in (".npz", ".npy"):
        from fem.io import load_arrays

        try:
            if data is None:
                return load_arrays(p), p
            return load_arrays(p.with_name(p.name + suffix), max_bytes=UPLOAD_ARRAY_BYTES, data=data), p
        except ValueError as exc:
            raise ImageError(str(exc).replace(p.name + suffix, p.name)) from None
    if suffix == ".csv":
        array, spacing = _read_csv(p, data)
        return {"array": array, **({"pixel_spacing_mm": np.array(spacing)} if spacing else {})}, p
    if suffix in (".dcm", ".dicom") or suffix == "":
        array, spacing, frame_time = _read_dicom(p, data)
        out = {"array": array}
        if spacing:
            out["pixel_spacing_mm"] = np.array(spacing)
        if frame_time:
            out["frame_time_s"] = np.array(frame_time)
        return out, p
    raise ImageError(f"{p}: unknown image format {suffix!r}; expected .npy, .npz, .csv or .dcm")


def _spacing_of(data: dict[str, np.ndarray], given: object, path: Path) -> tuple[float, float]:
    if given is not None:
        return check_spacing(given, "--pixel-spacing")
    if "pixel_spacing_mm" in data:
        return check_spacing(data["pixel_spacing_mm"], f"{path}: pixel_spacing_mm")
    raise ImageError(f"{path}: no pixel spacing in the file; give it (axial_mm, lateral_mm), "
                     "e.g. --pixel-spacing 0.2 0.2 (HTTP: pixel_spacing_mm=0.2,0.2)")


def _array_of(data: dict[str, np.ndarray], keys: tuple[str, ...], path: Path) -> np.ndarray:
    for k in (*keys, "array"):
        if k in data:
            return np.asarray(data[k])
    raise ImageError(f"{path}: no array under {' or '.join(map(repr, keys))}; found {sorted(data)}")


def read_strain_image(path: str | os.PathLike[str] | Upload, pixel_spacing_mm: object = None,
                      origin_mm: object = None) -> StrainImage:
    """Read a 2D axial strain image from a file or an ``Upload`` (see the module docstring for the formats)."""
    data, p = _load(path)
    array = _array_of(data, ("strain",), p)
    if array.ndim == 3 and array.shape[0] == 1:
        array = array[0]
    if array.ndim != 2:
        raise ImageError(f"{p}: strain image of shape {array.shape}; expected a 2D array (rows axial, columns lateral)")
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise ImageError(f"{p}: strain image of dtype {array.dtype}; expected real numbers (integers or floats)")
    if origin_mm is None and "origin_mm" in data:
        origin_mm = np.ravel(data["origin_mm"])  # check_origin says what is wrong with it
    spacing = _spacing_of(data, pixel_spacing_mm, p)  # its messages name the file already
    try:
        return StrainImage(array, spacing, origin_mm, source=str(p))
    except ImageError as exc:
        raise ImageError(f"{p}: {exc}") from None


def read_frames(path: str | os.PathLike[str], pixel_spacing_mm: object = None,
                frame_time_s: float | None = None) -> FrameStack:
    """Read a B-mode sequence: a multi-frame DICOM or a NumPy stack ``(n_frames, rows, cols)``."""
    data, p = _load(path)
    array = _array_of(data, ("frames",), p)
    if array.ndim == 4 and array.shape[-1] in (3, 4):  # colour DICOM frames: use the luminance
        array = array[..., :3].mean(axis=-1)
    if array.ndim != 3:
        raise ImageError(f"{p}: frames of shape {array.shape}; expected (n_frames, rows, columns)")
    if frame_time_s is None:
        if "frame_time_s" not in data:
            raise ImageError(f"{p}: no frame time in the file; give it, e.g. --frame-rate 32")
        frame_time_s = float(data["frame_time_s"])
    try:
        origin = tuple(np.ravel(data["origin_mm"])) if "origin_mm" in data else (0.0, 0.0)
        return FrameStack(array, _spacing_of(data, pixel_spacing_mm, p), frame_time_s, source=str(p), origin_mm=origin)
    except ImageError as exc:
        raise ImageError(f"{p}: {exc}") from None
