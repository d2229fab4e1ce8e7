"""``targetmotion elastography`` (strain image -> PhantomEstimate), ``strain`` (RF -> strain image) and
``track`` (B-mode sequence -> measurement file)."""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

from fem.io import atomic_write_text, dumps_json

logger = logging.getLogger(__name__)

_SETUP = "setup."
_INVERSE = "inverse."
_RF = "rf."
_DIC = "dic."


def add_image_options(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The options that turn a strain image into a ``PhantomEstimate`` (shared with ``plan --elastography``)."""
    from elastography.inverse import InverseConfig
    from elastography.pipeline import CompressionSetup
    from fem.cli import record_flags

    parser.add_argument("--pixel-spacing", nargs=2, type=float, metavar=("AXIAL_MM", "LATERAL_MM"),
                        help="pixel spacing, where the file does not carry it (.npy, plain CSV)")
    record_flags(parser, CompressionSetup, _SETUP, skip=("geometry", "support", "gel_modulus_kpa"))
    record_flags(parser, InverseConfig, _INVERSE, skip=("poisson_ratio",))


def _records(args: argparse.Namespace, prefix: str) -> dict[str, Any]:
    return {k[len(prefix):]: v for k, v in vars(args).items() if k.startswith(prefix) and v is not None}


def elastography_from_args(path: str, args: argparse.Namespace, **setup_fields: Any):  # noqa: ANN201
    """Read the image at ``path`` and run the pipeline with the options in ``args``."""
    from elastography.images import read_strain_image
    from elastography.inverse import InverseConfig
    from elastography.pipeline import CompressionSetup, run_elastography

    setup = CompressionSetup.from_dict({**_records(args, _SETUP), **setup_fields})
    config = InverseConfig.from_dict({**_records(args, _INVERSE), "poisson_ratio": setup.poisson_ratio})
    image = read_strain_image(path, pixel_spacing_mm=args.pixel_spacing)
    return run_elastography(image, setup, config)


def _elastography(args: argparse.Namespace) -> int:
    from elastography.pipeline import save_figure

    fields = {k: v for k, v in (("geometry", args.geometry), ("support", args.support),
                                ("gel_modulus_kpa", args.gel_modulus_kpa)) if v is not None}
    result = elastography_from_args(args.image, args, **fields)
    if args.figure:
        save_figure(result, args.figure)
        logger.info("figure: %s", args.figure)
    doc = result.to_dict()
    if args.out:
        atomic_write_text(args.out, dumps_json(doc, indent=1) + "\n")
        logger.info("estimate: %s (targetmotion plan --elastography %s)", args.out, args.out)
    print(dumps_json(doc) if args.json else result.summary())
    return 0


def _strain(args: argparse.Namespace) -> int:
    import numpy as np

    from elastography.rf import RFConfig, read_rf, strain_image_from_rf

    frames = read_rf(args.rf, sampling_mhz=args.sampling_mhz, line_pitch_mm=args.line_pitch_mm,
                     sound_speed_m_s=args.sound_speed_m_s)
    image = strain_image_from_rf(frames, RFConfig.from_dict(_records(args, _RF)))
    image.save(args.out)
    median = float(np.median(image.strain))
    summary = {"out": str(args.out), "shape": list(image.shape), "pixel_spacing_mm": list(image.pixel_spacing_mm),
               "median_strain": median}
    print(json.dumps(summary) if args.json else
          f"strain image {image.shape[0]} x {image.shape[1]} px of {image.pixel_spacing_mm[0]:.3f} x "
          f"{image.pixel_spacing_mm[1]:.3f} mm, median strain {median:.4f}: {args.out}")
    return 0


def _point(text: str) -> tuple[float, float]:
    try:
        depth, lateral = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"got {text!r}; expected DEPTH_MM,LATERAL_MM (e.g. 7.2,3.6)") from None
    return depth, lateral


def _track(args: argparse.Namespace) -> int:
    from elastography.images import read_frames
    from elastography.tracking import TrackingConfig, track_target, tracking_measurements
    from validation.measurements import write_measurements

    frame_time = 1.0 / args.frame_rate if args.frame_rate else None
    stack = read_frames(args.frames, pixel_spacing_mm=args.pixel_spacing, frame_time_s=frame_time)
    cfg = TrackingConfig.from_dict(_records(args, _DIC))
    track = track_target(stack, cfg, points_mm=args.point, centre_mm=args.centre, radius_mm=args.radius, n_points=args.n_points)
    table = tracking_measurements(track, condition=args.condition, geometry=args.geometry, support=args.support,
                                  indentation_mm=args.indentation_mm, repeat=args.repeat,
                                  indentation_speed_mm_s=args.speed)
    write_measurements(table, args.out)
    final = table.iloc[-1]
    print(dumps_json({"out": str(args.out), "rows": len(table), "final_motion_mm": float(final["target_motion_mm"])})
          if args.json else f"tracked {len(track.points_mm)} points over {len(table)} times; final motion "
          f"{final['target_motion_mm']:.4f} mm: {args.out}")
    return 0


def register(subparsers: Any) -> None:
    from elastography.rf import RFConfig
    from elastography.tracking import TrackingConfig
    from fem.cli import record_flags
    from fem.params import GEOMETRIES, SUPPORTS

    el = subparsers.add_parser("elastography", help="strain image -> modulus map -> skin/target parameters (PhantomEstimate)")
    el.add_argument("image", help="axial strain image: .npz, .npy, .csv or DICOM")
    add_image_options(el)
    el.add_argument("--geometry", choices=GEOMETRIES, help="the phantom's shape, for the estimate (default cube)")
    el.add_argument("--support", choices=SUPPORTS, help="the phantom's back support, for the estimate (default full)")
    el.add_argument("--gel-modulus-kpa", type=float, help="the gel's modulus (default 10 kPa)")
    el.add_argument("--figure", metavar="PATH", help="write strain image, modulus map and segmentation (paper's Fig. 6)")
    el.add_argument("--out", metavar="ESTIMATE.json", help="write the result (the planner reads it: plan --elastography)")
    el.add_argument("--json", action="store_true", help="print one JSON object")
    el.set_defaults(func=_elastography)

    st = subparsers.add_parser("strain", help="RF frames -> axial displacement -> strain image (.npz)")
    st.add_argument("rf", help="RF data .npz: 'rf' (2, samples, lines), 'sampling_mhz', 'line_pitch_mm'")
    st.add_argument("--out", required=True, metavar="STRAIN.npz", help="the strain image to write")
    st.add_argument("--sampling-mhz", type=float, metavar="MHZ", help="RF sampling rate, where the file does not carry it")
    st.add_argument("--line-pitch-mm", type=float, metavar="MM", help="distance between RF lines, where the file does not carry it")
    st.add_argument("--sound-speed-m-s", type=float, metavar="M_S", help="speed of sound (default 1540 m/s)")
    record_flags(st.add_argument_group("displacement and strain estimation (RFConfig)"), RFConfig, _RF)
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=_strain)

    tr = subparsers.add_parser("track", help="B-mode sequence -> target motion (DIC) -> measurement file")
    tr.add_argument("frames", help="multi-frame DICOM or .npz ('frames', 'pixel_spacing_mm', 'frame_time_s')")
    tr.add_argument("--out", required=True, metavar="M.csv", help="the measurement file to write")
    where = tr.add_argument_group("points to track (boundary points, or a circle to place them on)")
    where.add_argument("--point", action="append", type=_point, metavar="DEPTH_MM,LATERAL_MM", help="a point on the target (repeatable)")
    where.add_argument("--centre", nargs=2, type=float, metavar=("DEPTH_MM", "LATERAL_MM"), help="the target's centre in the first frame")
    where.add_argument("--radius", type=float, metavar="MM", help="the target's radius: points are placed on this circle")
    where.add_argument("--n-points", type=int, default=8, metavar="N", help="points on the circle (default 8, as the paper)")
    record_flags(tr.add_argument_group("DIC (section II-D; TrackingConfig)"), TrackingConfig, _DIC)
    meta = tr.add_argument_group("the condition (measurement-file columns)")
    meta.add_argument("--condition", required=True, metavar="LABEL", help="the experimental condition's label, e.g. cube-full-6mm")
    meta.add_argument("--geometry", choices=GEOMETRIES, default="cube", help="phantom shape (default cube)")
    meta.add_argument("--support", choices=SUPPORTS, default="full", help="back support (default full)")
    meta.add_argument("--indentation-mm", type=float, required=True, metavar="MM", help="the indentation reached in the sequence")
    meta.add_argument("--repeat", type=int, default=1, metavar="N", help="repetition index within the condition (default 1)")
    meta.add_argument("--speed", type=float, help="indentation speed, mm/s, if known (written to the file)")
    tr.add_argument("--pixel-spacing", nargs=2, type=float, metavar=("AXIAL_MM", "LATERAL_MM"),
                    help="pixel spacing, where the file does not carry it")
    tr.add_argument("--frame-rate", type=float, help="frames per second, where the file does not carry it")
    tr.add_argument("--json", action="store_true", help="print one JSON object")
    tr.set_defaults(func=_track)
