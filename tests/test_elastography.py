"""Elastography on synthetic data with known truth: inverse FE, segmentation, RF strain, B-mode tracking."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from skfem import asm

from elastography.forward import Phantom2D, plane_stress_lame, plane_stress_stiffness, simulate_strain_image, solve_forward
from elastography.images import FrameStack, ImageError, StrainImage, read_frames, read_strain_image
from elastography.inverse import InverseConfig, ReconstructionError, reconstruct, strain_problem
from elastography.pipeline import CompressionSetup, run_elastography, save_figure
from elastography.segment import combine_sd
from elastography.rf import RFConfig, estimate_displacement, simulate_rf, strain_image_from_rf
from elastography.tracking import TrackingConfig, simulate_bmode, track_target
from planner.cli import main
from validation.measurements import MeasurementError, read_measurements, validate_measurements

PX_MM = 0.09  # the paper's B-mode pixels


# --- images and readers -------------------------------------------------------------------------------

def _dicom(path, frames: np.ndarray, *, spacing=(0.2, 0.2), slope=1.0, frame_time_ms=None, pixels=True,
           ultrasound_regions=False, patient=None):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.6.1"  # ultrasound image storage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.Modality = "US"
    for key, value in (patient or {}).items():  # PatientName, PatientID, PatientBirthDate...
        setattr(ds, key, value)
    data = frames[None] if frames.ndim == 2 else frames
    ds.Rows, ds.Columns = data.shape[-2:]
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.RescaleSlope, ds.RescaleIntercept = slope, 0.0
    if data.shape[0] > 1:
        ds.NumberOfFrames = data.shape[0]
    if frame_time_ms:
        ds.FrameTime = frame_time_ms
    if ultrasound_regions:
        region = Dataset()
        region.PhysicalUnitsXDirection, region.PhysicalUnitsYDirection = 3, 3  # cm
        region.PhysicalDeltaX, region.PhysicalDeltaY = spacing[1] / 10.0, spacing[0] / 10.0
        ds.SequenceOfUltrasoundRegions = [region]
    elif spacing:
        ds.PixelSpacing = list(spacing)
    if pixels:
        ds.PixelData = np.round(data / slope).astype("<i2").tobytes()
    ds.save_as(path, enforce_file_format=True)
    return path


def test_strain_image_rejects_bad_arrays():
    with pytest.raises(ImageError, match=r"shape \(10,\); expected 2D"):
        StrainImage(np.zeros(10), (0.2, 0.2))
    bad = np.full((8, 8), -0.02)
    bad[3, 4] = np.nan
    with pytest.raises(ImageError, match=r"1 non-finite value.*index \(3, 4\)"):
        StrainImage(bad, (0.2, 0.2))
    with pytest.raises(ImageError, match="lateral spacing -0.2"):
        StrainImage(np.zeros((8, 8)), (0.2, -0.2))


def test_readers_npz_npy_csv_and_missing_spacing(tmp_path):
    strain = -0.02 * np.ones((12, 10)) - 0.001 * np.arange(10)
    img = StrainImage(strain, (0.1, 0.3), (0.05, -1.35), source="x")
    back = read_strain_image(img.save(tmp_path / "s.npz"))
    np.testing.assert_array_equal(back.strain, strain)
    assert back.pixel_spacing_mm == (0.1, 0.3) and back.origin_mm == (0.05, -1.35)
    np.save(tmp_path / "s.npy", strain)
    with pytest.raises(ImageError, match="no pixel spacing in the file.*--pixel-spacing"):
        read_strain_image(tmp_path / "s.npy")
    assert read_strain_image(tmp_path / "s.npy", pixel_spacing_mm=(0.1, 0.3)).shape == (12, 10)
    csv = tmp_path / "s.csv"
    csv.write_text("# pixel_spacing_mm: 0.1, 0.3\n" + "\n".join(",".join(map(str, r)) for r in strain))
    np.testing.assert_allclose(read_strain_image(csv).strain, strain)
    with pytest.raises(ImageError, match="expected a 2D array"):
        np.save(tmp_path / "cube.npy", np.zeros((3, 4, 5)))
        read_strain_image(tmp_path / "cube.npy", pixel_spacing_mm=(0.1, 0.1))
    with pytest.raises(ImageError, match="unknown image format '.png'"):
        (tmp_path / "s.png").write_bytes(b"x")
        read_strain_image(tmp_path / "s.png")


def test_dicom_strain_image_frames_and_errors(tmp_path):
    strain = -0.0001 * np.arange(1, 201).reshape(10, 20)
    path = _dicom(tmp_path / "strain.dcm", strain, spacing=(0.25, 0.5), slope=1e-4)
    img = read_strain_image(path)
    np.testing.assert_allclose(img.strain, strain, atol=1e-12)  # the modality LUT (rescale slope) applied
    assert img.pixel_spacing_mm == (0.25, 0.5)
    regions = _dicom(tmp_path / "us.dcm", strain, spacing=(0.09, 0.09), slope=1e-4, ultrasound_regions=True)
    assert read_strain_image(regions).pixel_spacing_mm == pytest.approx((0.09, 0.09))
    nospace = _dicom(tmp_path / "nospace.dcm", strain, spacing=None, slope=1e-4)
    with pytest.raises(ImageError, match="no pixel spacing"):
        read_strain_image(nospace)
    empty = _dicom(tmp_path / "empty.dcm", strain, pixels=False)
    with pytest.raises(ImageError, match=r"no pixel data \(PixelData"):
        read_strain_image(empty)
    (tmp_path / "junk.dcm").write_bytes(b"not a dicom file at all")
    with pytest.raises(ImageError, match="not a readable DICOM"):
        read_strain_image(tmp_path / "junk.dcm")
    movie = np.stack([np.full((20, 24), 10 * k) for k in range(5)]).astype(float)
    stack = read_frames(_dicom(tmp_path / "movie.dcm", movie, spacing=(0.09, 0.09), frame_time_ms=31.25))
    assert stack.frames.shape == (5, 20, 24) and stack.frame_time_s == pytest.approx(1 / 32)
    with pytest.raises(ImageError, match="no frame time"):
        read_frames(_dicom(tmp_path / "movie2.dcm", movie, spacing=(0.09, 0.09)))
    with pytest.raises(ImageError, match=r"at least 2"):
        FrameStack(movie[:1], (0.09, 0.09), 0.03)


# --- forward and inverse model ------------------------------------------------------------------------

@pytest.mark.parametrize("element", ["P2", "Q2"])
def test_forward_homogeneous_strain_is_uniform_closed_form(element):
    ph = Phantom2D(skin_modulus_ratio=1.0, target_modulus_ratio=1.0, compression_mm=0.8, mesh_size_mm=2.0, element=element)
    img = simulate_strain_image(ph, noise=0.0)
    np.testing.assert_allclose(img.strain, -0.8 / 40.0, rtol=1e-8)


def test_the_two_truths_agree():
    """Quadratic triangles and biquadratic quadrilaterals on their own meshes: the strain images agree
    away from the interfaces to a small fraction of a per cent, and each mesh is all of its kind."""
    ph = Phantom2D(skin_modulus_ratio=12.0, target_modulus_ratio=20.0, target_x_mm=1.3, skin_thickness_mm=1.3)
    p2, q2 = (solve_forward(ph.replaced(element=e)) for e in ("P2", "Q2"))
    assert p2.basis.mesh.t.shape[0] == 3 and q2.basis.mesh.t.shape[0] == 4
    a, b = (simulate_strain_image(s.phantom, noise=0.0, solution=s).strain for s in (p2, q2))
    rel = np.abs(b / a - 1.0)
    assert np.median(rel) < 1e-4 and np.sqrt(np.mean(rel ** 2)) < 0.005
    with pytest.raises(ValueError, match=r"Phantom2D.element: got 'P3'"):
        Phantom2D(element="P3")


def test_a_pixel_holds_its_areas_mean_strain():
    """The inverse model images its strain as the data were made: each pixel the mean over its area. Checked
    against brute force (a 48 x 48 midpoint rule per pixel, which cuts an element edge to 1/96 of a pixel)
    for a random displacement, with pixels not aligned with the elements."""
    from elastography.forward import locate, probe_matrix
    from elastography.inverse import _pixel_strain_operator

    cfg = InverseConfig(elements_axial=8, elements_lateral=6, element_mm=0.5, tissue_width_mm=5.0)
    image = StrainImage(np.full((13, 9), -0.01), (0.33, 0.37))
    prob = strain_problem(image, cfg)
    u = np.random.default_rng(3).normal(size=prob.op.basis.N)
    fast = (_pixel_strain_operator(prob) @ u).reshape(image.shape)
    zs, xs = image.axes_mm()
    sub = (np.arange(48) + 0.5) / 48 - 0.5
    Z = zs[:, None, None, None] + 0.33 * sub[None, :, None, None]
    X = xs[None, None, :, None] + 0.37 * sub[None, None, None, :]
    Z, X = (np.minimum(v, 4.0 - 1e-9) for v in np.broadcast_arrays(Z, X))  # the mesh is 4 mm deep
    pts = np.vstack([X.ravel() - prob.left_mm, Z.ravel() - prob.top_mm])
    slow = -(probe_matrix(prob.op.basis, pts, locate(prob.mesh, pts), gradient=(1, 1)) @ u).reshape(Z.shape).mean(axis=(1, 3))
    inside = zs + 0.165 <= 4.0  # pixels wholly within the mesh's depth
    np.testing.assert_allclose(fast[inside], slow[inside], atol=0.02 * np.abs(slow).max())


def test_inverse_assembly_matches_scikit_fem():
    cfg = InverseConfig(elements_axial=6, elements_lateral=5, element_mm=0.5)
    image = StrainImage(np.full((30, 25), -0.01), (0.1, 0.1))
    prob = strain_problem(image, cfg)
    rng = np.random.default_rng(1)
    E = np.exp(rng.normal(size=prob.mesh.nelements))
    lam, mu = plane_stress_lame(E, cfg.poisson_ratio)
    nqp = prob.op.basis.X.shape[1]
    K = asm(plane_stress_stiffness, prob.op.basis, lam=np.repeat(lam[:, None], nqp, 1), mu=np.repeat(mu[:, None], nqp, 1))
    K_ff, K_fd = prob.op.blocks(E)
    np.testing.assert_allclose(K_ff.toarray(), K[prob.op.free][:, prob.op.free].toarray(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(K_fd.toarray(), K[prob.op.free][:, prob.op.fixed].toarray(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("width", [0.0, 40.0])
def test_inverse_homogeneous_image_gives_unit_modulus_in_one_iteration(width):
    cfg = InverseConfig(tissue_width_mm=width)
    assert cfg.padding_elements == (20 if width else 0)
    m = reconstruct(StrainImage(np.full((150, 150), -0.03), (0.2, 0.2)), cfg)
    np.testing.assert_allclose(m.modulus, 1.0, rtol=1e-9)
    assert m.converged and m.iterations == 1 and m.modulus.shape == (120, 120)


def test_a_mirror_symmetric_image_gives_a_symmetric_answer():
    """The model strain is evaluated at the element centres: a left-right symmetric, noise-free image gives a
    modulus map symmetric to round-off and the target on the axis (a 2 x 2 Gauss point put it 0.075 mm off)."""
    img = simulate_strain_image(Phantom2D(skin_modulus_ratio=10.0, target_modulus_ratio=10.0, target_x_mm=0.0), noise=0.0)
    sym = StrainImage(0.5 * (img.strain + img.strain[:, ::-1]), img.pixel_spacing_mm, img.origin_mm)
    E = reconstruct(sym).modulus
    assert np.abs(E - E[:, ::-1]).max() <= 1e-9 * E.max()
    assert abs(run_elastography(sym).segmentation.values["target_x_mm"]) <= 0.003


def test_inverse_errors_name_what_is_wrong():
    with pytest.raises(ReconstructionError, match=r"inverse mesh .* 30 x 30 mm\) is larger than the strain image .* 10 x 10 mm"):
        reconstruct(StrainImage(np.full((50, 50), -0.02), (0.2, 0.2)))
    with pytest.raises(ReconstructionError, match="median strain is 0"):
        reconstruct(StrainImage(np.zeros((150, 150)), (0.2, 0.2)))
    with pytest.raises(ValueError, match=r"InverseConfig.relaxation: got 0.0"):
        InverseConfig(relaxation=0.0)
    with pytest.raises(ValueError, match=r"InverseConfig.tissue_width_mm: got 10; expected 0 .* or at least the image's width, 30 mm"):
        InverseConfig(tissue_width_mm=10.0)
    with pytest.raises(ValueError, match=r"InverseConfig.tissue_width_mm: got 1000"):
        InverseConfig(tissue_width_mm=1000.0)


@pytest.mark.parametrize("element", ["P2", "Q2"])
def test_noise_free_images_from_both_truths_read_right(element):
    """The inverse model's own error, on a stiff skin and a large, off-centre target: every length within
    0.1 mm and every ratio within 5 % (scripts/elastography_bias.py holds it over 20 phantoms), and the
    reported sd covers each error within 2 sd."""
    truth = {"skin_thickness_mm": 1.28, "skin_modulus_ratio": 24.4, "target_modulus_ratio": 3.3,
             "target_diameter_mm": 9.6, "target_depth_mm": 19.5, "target_x_mm": 3.6}
    seg = run_elastography(simulate_strain_image(Phantom2D(element=element, **truth), noise=0.0)).segmentation
    for field, value in truth.items():
        fitted = seg.values[field]
        if field.endswith("_mm"):
            assert abs(fitted - value) <= 0.1, (field, fitted)
        else:
            assert abs(fitted / value - 1) <= 0.05, (field, fitted)
        assert abs(fitted - value) <= 2 * seg.sd[field], (field, fitted, seg.sd[field])


def test_the_uncertainty_follows_the_noise():
    """No floor: the statistical sd grows with the noise (sandwich covariance), and the total is never below
    the model error."""
    ph = Phantom2D(skin_modulus_ratio=8.0, target_modulus_ratio=8.0)
    sol = solve_forward(ph)
    low, high = (run_elastography(simulate_strain_image(ph, noise=n, seed=1, solution=sol)).segmentation for n in (0.02, 0.10))
    for field in low.sd:
        assert high.sd_statistical[field] > 2.0 * low.sd_statistical[field] > 0, field
        for seg in (low, high):
            model_only = combine_sd(field, 0.0, seg.values[field])
            assert seg.sd[field] == pytest.approx(math.hypot(seg.sd_statistical[field], model_only), rel=1e-12), field
            assert seg.sd[field] > model_only > 0, field


@pytest.fixture(scope="module")
def phantoms():
    """Strain images (5 % noise) of phantoms whose skin and target are 5, 17.6 and 50 times the gel."""
    out = {}
    for ratio, depth, diameter, x, skin in ((5.0, 18.0, 7.0, 1.5, 1.2), (17.6, 20.0, 8.0, 0.0, 1.5), (50.0, 21.0, 9.0, -2.0, 1.8)):
        ph = Phantom2D(skin_modulus_ratio=ratio, target_modulus_ratio=ratio, target_depth_mm=depth,
                       target_diameter_mm=diameter, target_x_mm=x, skin_thickness_mm=skin)
        out[ratio] = (ph, simulate_strain_image(ph, noise=0.05, seed=int(ratio)))
    return out


def test_non_converging_reconstruction_reports_history(phantoms):
    _, image = phantoms[50.0]
    with pytest.raises(ReconstructionError, match=r"did not converge in 3 iterations: the RMS modulus change was still .*Try more"):
        reconstruct(image, InverseConfig(max_iterations=3, tolerance=1e-6))
    m = reconstruct(image, InverseConfig(max_iterations=3, tolerance=1e-6), strict=False)
    assert not m.converged and m.iterations == 3


@pytest.mark.parametrize("ratio", [5.0, 17.6, 50.0])
def test_recovers_ratios_within_5_percent_and_geometry_within_a_tenth_mm(phantoms, ratio):
    """With 5 % noise: the bounds the issue set for noise-free images hold, and the sd covers each error."""
    ph, image = phantoms[ratio]
    result = run_elastography(image)
    v, sd = result.segmentation.values, result.segmentation.sd
    assert result.modulus_map.converged
    for field in ("skin_modulus_ratio", "target_modulus_ratio"):
        assert v[field] == pytest.approx(ratio, rel=0.05), field
        assert abs(v[field] - ratio) <= 2.0 * sd[field], field  # the stated uncertainty covers the error
    for field in ("skin_thickness_mm", "target_depth_mm", "target_diameter_mm", "target_x_mm"):
        assert v[field] == pytest.approx(getattr(ph, field), abs=0.1), field
    est = result.estimate
    assert est.target_depth_mm == v["target_depth_mm"] and est.offset_mm == pytest.approx(ph.target_x_mm, abs=0.1)
    assert est.skin_modulus_ratio_sd == sd["skin_modulus_ratio"] and est.gel_modulus_kpa == 10.0


@pytest.mark.parametrize("ratio", [5.0, 17.6])
def test_additive_noise_of_five_percent_of_the_gel_strain(ratio):
    """Noise of 5 % of the gel's strain is 5 % / ratio of the skin's and target's own: at 50 that is 2.5x
    their signal per pixel and the skin ratio scatters by about 15 % between seeds (stated in the README)."""
    ph = Phantom2D(skin_modulus_ratio=ratio, target_modulus_ratio=ratio)
    v = run_elastography(simulate_strain_image(ph, noise=0.05, noise_kind="additive", seed=7)).segmentation.values
    assert v["skin_modulus_ratio"] == pytest.approx(ratio, rel=0.10)
    assert v["target_modulus_ratio"] == pytest.approx(ratio, rel=0.10)
    assert v["target_diameter_mm"] == pytest.approx(8.0, abs=0.5)
    assert v["skin_thickness_mm"] == pytest.approx(1.5, abs=0.5)


def test_a_shifted_image_origin_shifts_the_answer_not_the_fit(phantoms):
    """Depth and lateral position follow the image's origin; the ratios and sizes do not change."""
    _, image = phantoms[5.0]
    first = run_elastography(image)
    centred = first.segmentation.values
    z0, x0 = image.origin_mm
    shifted = StrainImage(image.strain, image.pixel_spacing_mm, (z0, x0 + 15.0))  # lateral 0 at the left edge
    second = run_elastography(shifted, CompressionSetup(indentor_x_mm=15.0))  # the needle's axis moves with it
    moved = second.segmentation.values
    assert second.estimate.offset_mm == pytest.approx(first.estimate.offset_mm, abs=0.01)  # the fit's own tolerance
    assert moved["target_x_mm"] == pytest.approx(centred["target_x_mm"] + 15.0, abs=0.01)
    for f in ("target_modulus_ratio", "skin_modulus_ratio", "target_diameter_mm", "target_depth_mm", "skin_thickness_mm"):
        assert moved[f] == pytest.approx(centred[f], rel=2e-3), f
    bare = StrainImage(image.strain, image.pixel_spacing_mm)  # no origin: top edge at depth 0, centred
    assert bare.origin_mm == pytest.approx(image.origin_mm)


def test_figure_and_no_target_error(phantoms, tmp_path):
    _, image = phantoms[17.6]
    result = run_elastography(image, CompressionSetup(indentor_x_mm=2.0))
    assert result.estimate.offset_mm == pytest.approx(result.segmentation.values["target_x_mm"] - 2.0)
    png = save_figure(result, tmp_path / "fig6.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plain = simulate_strain_image(Phantom2D(target_modulus_ratio=1.0, mesh_size_mm=1.2), noise=0.02)
    with pytest.raises(ReconstructionError, match="no target found"):
        run_elastography(plain)


# --- RF -> displacement -> strain -------------------------------------------------------------------

def test_rf_displacement_and_strain_against_the_known_field():
    ph = Phantom2D(compression_mm=0.4, mesh_size_mm=1.0)
    sol = solve_forward(ph)

    def field(z, x):
        s = sol.sample(z, x)
        return s["u_axial_mm"], s["u_lateral_mm"]

    frames = simulate_rf(field, seed=1)  # 7.5 MHz pulse, 39 MHz sampling
    assert frames.sample_mm == pytest.approx(1540e3 / (2 * 39e6))
    disp = estimate_displacement(frames, RFConfig())
    Z, X = np.meshgrid(disp.depth_mm, disp.lateral_mm, indexing="ij")
    truth = sol.sample(Z, X)
    uniform = (Z > 4) & (Z < 12)  # gel between the skin and the target
    rms_um = 1e3 * np.sqrt(np.mean((disp.displacement_mm - truth["u_axial_mm"])[uniform] ** 2))
    assert rms_um <= 2.0
    img = strain_image_from_rf(frames)
    assert np.mean(img.strain[uniform]) == pytest.approx(np.mean(truth["strain"][uniform]), rel=0.10)
    assert np.median(np.abs(img.strain[uniform] / truth["strain"][uniform] - 1)) < 0.10


# --- B-mode tracking ---------------------------------------------------------------------------------

def _indentation_sequence(seed: int):
    fps, n = 32, 128  # the paper's 4 s at 32 frames/s
    ramp = np.clip(np.arange(n) / fps / 3.0, 0.0, 1.0)  # 6 mm at 2 mm/s, then hold
    shift_mm = np.column_stack([0.21 * ramp, 0.55 * ramp])  # (axial, lateral): 6-7 pixels, as in the paper
    frames = simulate_bmode(shift_mm / PX_MM, seed=seed)
    return FrameStack(frames, (PX_MM, PX_MM), 1.0 / fps), shift_mm


@pytest.mark.parametrize("seed", [3, 4])
def test_tracking_within_a_hundredth_of_a_millimetre(seed):
    stack, shift_mm = _indentation_sequence(seed)
    track = track_target(stack, TrackingConfig(), centre_mm=(80 * PX_MM, 80 * PX_MM), radius_mm=40 * PX_MM)
    truth = shift_mm[:: TrackingConfig().frame_step]
    assert track.mean_mm.shape == truth.shape
    assert np.abs(track.mean_mm - truth).max() <= 0.01
    comp = track.components()
    assert np.abs(comp["U"] - np.hypot(*truth.T)).max() <= 0.01
    np.testing.assert_allclose(comp["v"], track.mean_mm[:, 1])  # the indentor moves along the image's lateral axis


def test_the_papers_every_step_templates_accumulate_the_subpixel_bias():
    stack, shift_mm = _indentation_sequence(3)
    truth = shift_mm[::2]
    err = {}
    for ref in ("previous", "first"):
        track = track_target(stack, TrackingConfig(reference=ref), centre_mm=(80 * PX_MM, 80 * PX_MM), radius_mm=40 * PX_MM)
        err[ref] = float(np.abs(track.mean_mm - truth).max())
    assert err["first"] <= 0.01 < err["previous"] < 0.15  # README: 0.06 mm with the paper's scheme
    # Renewing a template whenever the correlation is imperfect (1.0: at every step with motion) brings the
    # per-step bias back.
    renewing = track_target(stack, TrackingConfig(min_correlation=1.0), centre_mm=(80 * PX_MM, 80 * PX_MM), radius_mm=40 * PX_MM)
    assert float(np.abs(renewing.mean_mm - truth).max()) > 2 * err["first"]


def test_tracking_errors(tmp_path):
    stack, _ = _indentation_sequence(3)
    with pytest.raises(ImageError, match="needs the points"):
        track_target(stack)
    with pytest.raises(ImageError, match="within 16 px of the image edge"):
        track_target(stack, points_mm=[(0.5, 7.0)])
    jump = FrameStack(simulate_bmode(np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 9.0]]), seed=1), (PX_MM, PX_MM), 0.03)
    with pytest.raises(ImageError, match="edge of the 30 px search"):
        track_target(jump, points_mm=[(7.2, 7.2)])
    moved = FrameStack(stack.frames[:4], stack.pixel_spacing_mm, stack.frame_time_s, origin_mm=(1.0, -2.0))
    assert read_frames(moved.save(tmp_path / "m.npz")).origin_mm == (1.0, -2.0)


# --- CLI end to end -----------------------------------------------------------------------------------

def test_cli_elastography_and_plan_from_the_image(phantoms, planning_model_dir, tmp_path, capsys):
    ph, image = phantoms[17.6]
    path = image.save(tmp_path / "strain.npz")
    assert main(["elastography", str(path), "--figure", str(tmp_path / "f.png"), "--out", str(tmp_path / "e.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["estimate"]["target_modulus_ratio"] == pytest.approx(17.6, rel=0.1)
    assert (tmp_path / "f.png").is_file() and json.loads((tmp_path / "e.json").read_text())["estimate"] == doc["estimate"]
    assert main(["plan", "--elastography", str(path), "--model", str(planning_model_dir), "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["status"] == "ok" and plan["input_samples"] > 1  # the estimate's uncertainty is sampled
    fitted = doc["estimate"]
    assert plan["params"]["target_depth_mm"] == pytest.approx(fitted["target_depth_mm"])
    assert plan["params"]["skin_modulus_mpa"] == pytest.approx(fitted["skin_modulus_ratio"] * 0.01)
    np.save(tmp_path / "bare.npy", image.strain)
    assert main(["elastography", str(tmp_path / "bare.npy")]) == 2
    assert "no pixel spacing" in capsys.readouterr().err
    assert main(["plan", "--elastography", str(tmp_path / "bare.npy"), "--pixel-spacing", "0.2", "0.2",
                 "--indentor-x-mm", "1.0", "--model", str(planning_model_dir), "--json"]) == 0
    bare = json.loads(capsys.readouterr().out)  # no origin in a .npy: the image starts at the skin, centred
    assert bare["params"]["offset_mm"] == pytest.approx(fitted["offset_mm"] - 1.0, abs=1e-6)


def test_cli_track_writes_a_measurement_file(tmp_path, capsys):
    stack, shift_mm = _indentation_sequence(4)
    path = stack.save(tmp_path / "movie.npz")
    out = tmp_path / "m.csv"
    assert main(["track", str(path), "--out", str(out), "--centre", str(80 * PX_MM), str(80 * PX_MM), "--radius",
                 str(40 * PX_MM), "--condition", "cube-full-6mm", "--indentation-mm", "6", "--json"]) == 0
    table = read_measurements(out)
    assert len(table) == 64 and table["time_s"].iloc[1] == pytest.approx(2 / 32)
    assert table["target_motion_mm"].iloc[-1] == pytest.approx(np.hypot(*shift_mm[-2]), abs=0.01)
    assert set(table["condition"]) == {"cube-full-6mm"}


def test_cli_strain_from_rf(tmp_path, capsys):
    frames = simulate_rf(lambda z, x: (-0.01 * z, 0.0 * x), depth_mm=(2.0, 14.0), n_lines=8, seed=2)
    frames.save(tmp_path / "rf.npz")
    assert main(["strain", str(tmp_path / "rf.npz"), "--out", str(tmp_path / "s.npz"), "--json"]) == 0
    img = read_strain_image(tmp_path / "s.npz")
    assert np.median(img.strain) == pytest.approx(-0.01, rel=0.05)


# --- measurement files --------------------------------------------------------------------------------

def test_measurement_schema_errors():
    good = {"condition": ["a", "a"], "geometry": ["cube", "cube"], "support": ["full", "full"],
            "indentation_mm": [2.0, 2.0], "repeat": [1, 2], "target_motion_mm": [0.05, 0.06]}
    assert validate_measurements(pd.DataFrame(good))["repeat"].tolist() == [1, 2]
    with pytest.raises(MeasurementError, match="missing required column.*target_motion_mm"):
        validate_measurements(pd.DataFrame({k: v for k, v in good.items() if k != "target_motion_mm"}))
    with pytest.raises(MeasurementError, match=r"row 3, column target_motion_mm: got -0.06"):
        validate_measurements(pd.DataFrame({**good, "target_motion_mm": [0.05, -0.06]}))
    with pytest.raises(MeasurementError, match=r"row 2, column geometry: got 'sphere'"):
        validate_measurements(pd.DataFrame({**good, "geometry": ["sphere", "cube"]}))
    with pytest.raises(MeasurementError, match=r"row 3, column repeat"):
        validate_measurements(pd.DataFrame({**good, "repeat": [1, 1.5]}))
