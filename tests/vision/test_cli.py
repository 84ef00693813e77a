"""CLI: simulate xray -> detect-tip -> tips.json, image-points, bad input, train-tip round trip."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ctendo_cli.io.artifacts import IMAGE_CORRESPONDENCES, TIPS, XRAY_FRAMES, read_json, read_npz


def _run(*args):
    return subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def xray_dir(cli_inputs, tmp_path_factory):
    ct, path = cli_inputs
    out = tmp_path_factory.mktemp("xr")
    r = _run("simulate", "xray", "--ct", str(ct), "--path", str(path), "--n-frames", "5", "--seed", "0",
             "--out-dir", str(out), "--no-scope-fraction", "0.2", "--occlusion", "random")
    assert r.returncode == 0, r.stderr
    return out


def test_simulate_xray_writes_frames_with_truth(xray_dir):
    art = read_npz(xray_dir / "frames.npz", XRAY_FRAMES)
    imgs = art["images"]
    assert imgs.shape == (5, 512, 512) and imgs.dtype == np.float32
    assert art["masks"].shape == imgs.shape and art["centerlines_base"].shape == (5, 64, 3)
    has = art["has_scope"]
    assert np.all(np.isfinite(art["tip_uv"][has])) and np.all(np.isnan(art["tip_uv"][~has]))
    import cv2

    png = cv2.imread(str(xray_dir / "frame_0000.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and np.allclose(png / 65535.0, imgs[0], atol=1e-4)
    assert np.array_equal(np.load(xray_dir / "frame_0001.npy"), imgs[1])


def test_detect_tip_on_frames(xray_dir, tmp_path):
    out = tmp_path / "tips.json"
    r = _run("detect-tip", str(xray_dir / "frames.npz"), "--out", str(out), "--overlays", str(tmp_path / "ov"))
    assert r.returncode == 0, r.stderr
    doc = read_json(out, TIPS)
    art = read_npz(xray_dir / "frames.npz", XRAY_FRAMES)
    rows = doc["frames"]
    assert len(rows) == 5 and doc["method"] == "heatmap"
    for row, tip, has in zip(rows, art["tip_uv"], art["has_scope"]):
        assert row["found"] == bool(has)
        if has:
            assert np.hypot(row["u"] - tip[0], row["v"] - tip[1]) < 3.0
    # overlays named after their frames; tips.json names each frame's overlay
    want = [f"frames_{k:04d}_overlay.png" for k in range(5)]
    assert sorted(p.name for p in (tmp_path / "ov").iterdir()) == want
    assert [row["overlay"] for row in rows] == want
    # the pixel size the frames file records (simulate xray: the C-arm's at the isocentre)
    recorded = read_npz(xray_dir / "frames.npz", XRAY_FRAMES).meta["pixel_mm_at_iso"]
    assert doc["pixel_mm_source"] == "npz" and all(row["pixel_mm"] == recorded for row in rows)
    # Folder of PNGs and video mode.
    out2 = tmp_path / "tips2.json"
    r = _run("detect-tip", str(xray_dir), "--out", str(out2), "--track")
    assert r.returncode == 0, r.stderr
    rows2 = read_json(out2, TIPS)["frames"]
    assert len(rows2) == 10  # 5 PNG + 5 NPY files
    assert all("predicted" in row for row in rows2)


@pytest.mark.parametrize("make, msg", [
    (lambda p: p.write_bytes(b"not a png"), "not a readable PNG"),
    (lambda p: np.save(p.with_suffix(".npy"), np.ones((2, 2, 2, 2))), "2-D"),
    (lambda p: np.save(p.with_suffix(".npy"), np.zeros((128, 128))), "empty"),
])
def test_detect_tip_bad_input_exits_1(tmp_path, make, msg):
    src = tmp_path / "frame.png"
    make(src)
    if not src.exists():
        src = src.with_suffix(".npy")
    out = tmp_path / "tips.json"
    r = _run("detect-tip", str(src), "--out", str(out))
    assert r.returncode == 1
    assert msg in r.stderr and "ctendo: error:" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_simulate_image_points(cli_inputs, tmp_path):
    _, path = cli_inputs
    out = tmp_path / "image-points.json"
    r = _run("simulate", "image-points", "--path", str(path), "--seed", "0", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc = read_json(out, IMAGE_CORRESPONDENCES)
    px, mm = np.array(doc["image_px"]), np.array(doc["plane_mm"])
    assert px.shape == mm.shape and len(px) >= 20 and sum(doc["outlier_truth"]) == 3
    r2 = _run("simulate", "image-points", "--path", str(path), "--seed", "0", "--out", str(tmp_path / "b.json"))
    assert r2.returncode == 0, r2.stderr
    assert json.loads((tmp_path / "b.json").read_text())["image_px"] == doc["image_px"]


def test_detect_tip_reads_multiframe_dicom(xray_dir, tmp_path):
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    art = read_npz(xray_dir / "frames.npz", XRAY_FRAMES)
    frames16 = np.round(art["images"][:3] * 4095).astype(np.uint16)
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"  # X-ray angiographic image
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(str(tmp_path / "cine.dcm"), {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.Modality = "XA"
    ds.Rows, ds.Columns, ds.NumberOfFrames = 512, 512, 3
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 12, 11, 0
    ds.PixelData = frames16.tobytes()
    ds.save_as(tmp_path / "cine.dcm", enforce_file_format=True)
    out = tmp_path / "tips.json"
    r = _run("detect-tip", str(tmp_path / "cine.dcm"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    rows = read_json(out, TIPS)["frames"]
    assert [row["source"] for row in rows] == ["cine.dcm[0]", "cine.dcm[1]", "cine.dcm[2]"]
    for row, tip, has in zip(rows, art["tip_uv"][:3], art["has_scope"][:3]):
        if has and row["found"]:
            assert np.hypot(row["u"] - tip[0], row["v"] - tip[1]) < 3.0
