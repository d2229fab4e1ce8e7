"""The planning station's parts without a browser: the section's outlines, the sensitivity, uploads read in memory,
the access token."""

from __future__ import annotations


import numpy as np
import pytest

from fem.params import CUBE_SIZE_MM, HEMISPHERE_RADIUS_MM, PhantomParams
from planner.section import section, to_image


def test_the_section_is_the_phantom_in_the_image_frame():
    s = section(PhantomParams(support="partial", support_removed_fraction=0.25, offset_mm=3.0, target_depth_mm=18.0))
    phantom = np.array(s["phantom"])
    assert phantom[0].tolist() == phantom[-1].tolist()  # closed
    assert s["extent_mm"] == {"lateral": [-20.0, 20.0], "depth": [0.0, CUBE_SIZE_MM + 1.5]}
    assert np.array(s["gel"])[:, 1].min() == pytest.approx(1.5)  # the skin lies above the gel
    assert s["target"]["centre_mm"] == [3.0, 18.0]
    # A quarter of the back face freed on the +x side: held from -20 to +10 mm.
    (seg,) = s["supported"]
    assert np.array(seg)[:, 0].tolist() == [-20.0, 10.0] and set(np.array(seg)[:, 1]) == {CUBE_SIZE_MM + 1.5}

    h = section(PhantomParams(geometry="hemisphere", skin_thickness_mm=2.0))
    gel, outer = np.array(h["gel"]), np.array(h["phantom"])
    frame = h["frame"]
    origin = np.array(frame["reference_origin_mm"])
    # Every gel point lies on the 50 mm circle or its base; the reference origin maps to (0, 0).
    back = origin + gel[:, 1, None] * np.array(frame["needle_direction"]) + gel[:, 0, None] * np.array(frame["lateral_axis"])
    radius = np.hypot(back[:, 0], back[:, 2])
    assert np.all((np.abs(radius - HEMISPHERE_RADIUS_MM) < 1e-3) | (np.abs(back[:, 2]) < 1e-3))
    assert to_image(origin, origin, np.array(frame["lateral_axis"]), np.array(frame["needle_direction"]))[0].tolist() == [0.0, 0.0]
    assert outer[:, 1].min() < gel[:, 1].min() and h["target"]["centre_mm"] == [0.0, 25.0]


def test_sensitivity_moves_each_parameter_both_ways_or_one_at_an_edge():
    from planner.planning import Planner
    from planner.station import SENSITIVITY_STEPS, sensitivity

    planner = Planner.load("champion")
    params = PhantomParams(offset_mm=2.0)
    rows = sensitivity(planner, params, 6.0, 0.1)
    assert {r["name"] for r in rows} == set(SENSITIVITY_STEPS)
    assert [abs(r["change_mm"]) for r in rows] == sorted((abs(r["change_mm"]) for r in rows), reverse=True)
    thick = next(r for r in rows if r["name"] == "skin_thickness_mm")
    up = planner.predict(params.replaced(skin_thickness_mm=1.7), 6.0, 0.1)["motion_mm"]
    down = planner.predict(params.replaced(skin_thickness_mm=1.3), 6.0, 0.1)["motion_mm"]
    assert thick["change_mm"] == pytest.approx((up - down) / 2) and thick["low"] == pytest.approx(1.3)
    # At the allowed range's edge only one side moves, and the change is that side's.
    edge = PhantomParams(skin_thickness_mm=0.3)
    one = next(r for r in sensitivity(planner, edge, 6.0, 0.1, {"skin_thickness_mm": 0.2}) if r["name"] == "skin_thickness_mm")
    assert one["low"] == 0.3 and one["high"] == pytest.approx(0.5)
    assert one["change_mm"] == pytest.approx(one["motion_high_mm"] - one["motion_low_mm"])


def test_an_upload_reads_as_its_file_does(tmp_path):
    from elastography.images import ImageError, StrainImage, Upload, read_strain_image
    from test_elastography import _dicom

    strain = -0.02 * (1 + 0.1 * np.random.default_rng(0).random((24, 30)))
    image = StrainImage(strain, (0.2, 0.25))
    npz = image.save(tmp_path / "s.npz")
    csv = tmp_path / "s.csv"
    csv.write_text("# pixel_spacing_mm: 0.2, 0.25\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in strain))
    dcm = _dicom(tmp_path / "s.dcm", strain, spacing=(0.2, 0.25), slope=1e-6)
    for path, suffix in ((npz, "npz"), (csv, "csv"), (dcm, "dcm")):
        from_file, from_memory = read_strain_image(path), read_strain_image(Upload(path.read_bytes(), suffix))
        assert np.array_equal(from_file.strain, from_memory.strain) and from_file.pixel_spacing_mm == from_memory.pixel_spacing_mm
        assert from_memory.source == "uploaded image"  # the file's name is not kept
    np.save(tmp_path / "a.npy", strain)
    assert read_strain_image(Upload((tmp_path / "a.npy").read_bytes(), ".npy"), pixel_spacing_mm=(0.2, 0.2)).shape == (24, 30)
    with pytest.raises(ImageError, match=r"^uploaded image: not a NumPy .npz archive"):
        read_strain_image(Upload(b"PK-not-a-zip", "npz"))
    with pytest.raises(ImageError, match=r"^uploaded image: not a readable DICOM file"):
        read_strain_image(Upload(b"\x00" * 10, "dcm"))
    with pytest.raises(ImageError, match=r"^uploaded image: not a UTF-8 text"):
        read_strain_image(Upload(b"\xff\xfe\x00", "csv"))
    with pytest.raises(ImageError, match=r"^uploaded image: unknown image format 'tif'; expected one of .npz"):
        Upload(b"x", "tif")
    # What a fuzzer sends: each a one-line ImageError, never another exception.
    import io
    import zipfile

    def npz(**arrays) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        return buf.getvalue()

    spacing = np.array([0.2, 0.2])
    bad = {
        "a scalar origin": npz(strain=strain, pixel_spacing_mm=spacing, origin_mm=np.array(3.0)),
        "complex pixels": npz(strain=strain.astype(complex), pixel_spacing_mm=spacing),
    }
    claim = io.BytesIO()
    np.lib.format.write_array_header_1_0(claim, {"descr": "<f8", "fortran_order": False, "shape": (20000, 20000)})
    bad["a header claiming 3 GiB"] = claim.getvalue()
    corrupt = io.BytesIO()
    with zipfile.ZipFile(corrupt, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("strain.npy", b"\x93NUMPY" + b"x" * 200)
    raw = bytearray(corrupt.getvalue())
    raw[60:80] = b"\xff" * 20  # damage the deflated stream
    bad["a damaged archive"] = bytes(raw)
    for what, data in bad.items():
        with pytest.raises(ImageError, match=r"^uploaded image"):
            read_strain_image(Upload(data, "npy" if what.startswith("a header") else "npz"))
            pytest.fail(what)
    one = _dicom(tmp_path / "one.dcm", strain, spacing=None, slope=1e-6)
    import pydicom

    ds = pydicom.dcmread(one)
    ds.PixelSpacing = 0.2  # one value where two belong
    ds.save_as(one)
    with pytest.raises(ImageError, match=r"^uploaded image: PixelSpacing: got 1 value\(s\) \(0.2,\); expected two"):
        read_strain_image(Upload(one.read_bytes(), "dcm"))


def test_the_token_is_asked_beyond_loopback_only(tmp_path, monkeypatch):
    from planner.commands import TOKEN_ENV, TOKEN_FILE, is_loopback, server_token

    assert all(map(is_loopback, ("127.0.0.1", "127.8.0.1", "::1", "[::1]", "localhost")))
    assert not any(map(is_loopback, ("0.0.0.0", "::", "192.168.1.20", "ward-pc.local")))
    monkeypatch.setenv("TARGETMOTION_HOME", str(tmp_path))
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    assert server_token("127.0.0.1") == (None, "")
    token, source = server_token("0.0.0.0")
    assert source.endswith("(new)") and (tmp_path / TOKEN_FILE).stat().st_mode & 0o077 == 0
    assert server_token("0.0.0.0") == (token, str(tmp_path / TOKEN_FILE)) and len(token) >= 24  # kept, not renewed
    monkeypatch.setenv(TOKEN_ENV, "from-the-environment")
    assert server_token("10.0.0.5") == ("from-the-environment", f"${TOKEN_ENV}")


def test_bad_server_options_exit_2(capsys):
    from planner.cli import main

    assert main(["station", "--port", "70000", "--no-open"]) == 2
    assert "--port: got 70000; allowed: 0 to 65535" in capsys.readouterr().err
