"""The detector facade, tracking, overlays, plug-ins, frame readers' pixel sizes."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.config import load_detect_config, scope_width_px
from ctendo_cli.vision.detector import TipDetector, detect_tip
from ctendo_cli.vision.overlay import overlay, overlay_name
from ctendo_cli.vision.tracking import TipTracker
from ctendo_cli.vision.types import TipDetection

from .conftest import scope_frames


@pytest.mark.parametrize("bad, msg", [
    (np.zeros((4, 4, 4)), "2-D"),
    (np.full((64, 64), np.nan), "no finite pixel"),
    (np.zeros((64, 64), complex), "real numeric"),
    (np.array([["a"] * 64] * 64), "real numeric"),
])
def test_bad_images_raise(bad, msg):
    with pytest.raises(CtendoError, match=msg):
        detect_tip(bad, method="classic")


def test_unknown_method_and_bad_pixel_size_are_errors():
    with pytest.raises(CtendoError, match="unknown detection method"):
        TipDetector("magic")
    with pytest.raises(CtendoError, match="positive"):
        TipDetector("classic", pixel_mm=float("nan"))


def test_scope_width_derives_from_diameter_and_pixel_size():
    assert scope_width_px(0.25) == pytest.approx(12.0)
    assert scope_width_px(0.8) == pytest.approx(3.75)
    assert TipDetector("classic", pixel_mm=0.5).width_px == pytest.approx(6.0)


def test_tracker_predicts_hidden_tips_and_gates_jumps():
    tr = TipTracker(accel_px_s2=50.0, meas_px=0.5)
    rng = np.random.default_rng(0)
    v = np.array([30.0, -12.0])  # px/s
    for k in range(30):
        t = k / 15
        truth = np.array([100.0, 200.0]) + v * t
        det = TipDetection(True, truth + rng.normal(0, 0.3, 2), 1.0, 0.0)
        if 15 <= k < 20:
            det = None  # tip hidden: predicted from the velocity
        if k == 25:
            det = TipDetection(True, truth + [40.0, 0.0], 1.0, 0.0)  # a false detection
        out = tr.update(det, t)
        if 15 <= k < 20:
            assert out.predicted and np.linalg.norm(out.uv - truth) < 1.5
        if k == 25:
            assert out.gated and out.predicted and np.linalg.norm(out.uv - truth) < 1.5
    assert np.allclose(out.velocity_px_s, v, atol=6.0)


def test_tracker_reacquires_after_a_real_jump():
    tr = TipTracker(accel_px_s2=50.0, meas_px=0.5, reacquire=3)
    for k in range(10):
        tr.update(TipDetection(True, np.array([50.0, 50.0]), 1.0, 0.0), k / 15)
    outs = [tr.update(TipDetection(True, np.array([150.0, 80.0]), 1.0, 0.0), (10 + k) / 15)
            for k in range(4)]
    assert outs[0].gated and outs[1].gated
    assert np.allclose(outs[-1].uv, [150.0, 80.0], atol=1.0)


def test_overlay_names_follow_their_source_frames():
    assert overlay_name("frames.npz[3]") == "frames.npz_3.png"
    assert overlay_name("a b/c.png") == "a_b_c.png.png"
    det = TipDetection(True, np.array([20.0, 30.0]), 0.9, 0.0, axis=np.array([1.0, 0.0]),
                       mask=np.zeros((64, 64), bool))
    vis = overlay(np.random.default_rng(0).random((64, 64)), det)
    assert vis.shape == (64, 64, 3) and vis.dtype == np.uint8
    assert tuple(vis[30, 20]) == (0, 200, 0)  # the tip's cross, green when found


def test_plugin_segmenter_protocol(sim, tmp_path):
    import torch

    conv = torch.nn.Conv2d(1, 1, 5, padding=2)
    with torch.no_grad():
        k = torch.full((5, 5), 1.0 / 20)
        k[:, 2] = k[2, :] = 0.0
        k[2, 2] = -1.0 + 0.0
        conv.weight[:] = (k - k.mean())[None, None]
        conv.bias.zero_()
    w = tmp_path / "stand_in.pt"
    torch.save(conv.state_dict(), w)
    cfg = load_detect_config({"method": "plugin", "plugin": "tests.vision.stand_in_segmenter:StandInSegmenter",
                              "plugin_weights": str(w)})
    det = TipDetector("plugin", config=cfg)
    fr, _ = scope_frames(sim, 1, seed=15)[0]
    out = det.detect(fr.image)
    assert np.all(np.isfinite(out.uv)) and np.linalg.norm(out.uv - fr.tip_uv) < 3.0
    bad = load_detect_config({"method": "plugin", "plugin": "no_such_module:X"})
    with pytest.raises(CtendoError, match="cannot import"):
        TipDetector("plugin", config=bad)


def test_dicom_frames_carry_their_pixel_size(tmp_path):
    from pydicom.dataset import FileDataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    from ctendo_cli.vision.frames_io import load_frames

    def write(name, **tags):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = FileDataset(str(tmp_path / name), {}, file_meta=meta, preamble=b"\0" * 128)
        ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
        ds.Modality = "XA"
        ds.Rows, ds.Columns, ds.NumberOfFrames = 64, 64, 2
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 12, 11, 0
        for k, v in tags.items():
            setattr(ds, k, v)
        ds.PixelData = np.zeros((2, 64, 64), np.uint16).tobytes()
        ds.save_as(tmp_path / name, enforce_file_format=True)
        return tmp_path / name

    fr = load_frames(write("a.dcm", ImagerPixelSpacing=[0.3, 0.3], PixelSpacing=[0.2, 0.2]))
    assert [f.pixel_mm for f in fr] == [0.3, 0.3] and fr[1].source == "a.dcm[1]"
    assert load_frames(write("b.dcm"))[0].pixel_mm is None
    with pytest.raises(CtendoError, match="ImagerPixelSpacing must be two positive"):
        load_frames(write("c.dcm", ImagerPixelSpacing=[0.0, 0.3]))
