"""The learned detector: its decoding, its crops, its weights file and the shipped weights."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision import learned
from ctendo_cli.vision.config import load_detect_config
from ctendo_cli.vision.detector import TipDetector
from ctendo_cli.vision.net import STRIDE, load_onnx
from ctendo_cli.vision.train import heat_targets

from .conftest import scope_frames


@pytest.mark.parametrize("tip", [(20.0, 31.0), (20.3, 31.7), (47.49, 5.12)])
def test_heat_peak_decodes_the_training_target_to_subpixel(tip):
    heat = heat_targets(np.array([tip]), 64)[0]
    uv, peak = learned.peak_subpixel(heat)
    assert np.allclose(uv, tip, atol=0.02) and 0.6 < peak <= 1.0


def test_fine_crop_maps_frame_pixels_into_the_crop():
    img = np.zeros((100, 120), np.float32)
    img[40, 70] = 1.0
    for f in (0.5, 1.0, 1.7):
        crop, m = learned.fine_crop(img, np.array([70.0, 40.0]), f, 32)
        assert m[:, :2] @ [70.0, 40.0] + m[:, 2] == pytest.approx([15.5, 15.5])
        v, u = np.unravel_index(np.argmax(crop), crop.shape)
        assert abs(u - 15.5) <= 1.0 and abs(v - 15.5) <= 1.0


def test_pad_to_stride_and_confidence_are_monotone():
    assert learned.pad_to_stride(np.zeros((37, 50))).shape == (-(-37 // STRIDE) * STRIDE, -(-50 // STRIDE) * STRIDE)
    coef = learned.DEFAULT_CALIBRATION
    assert learned.confidence(0.9, 0.9, 0.0, coef) > learned.confidence(0.3, 0.3, 0.0, coef)
    assert learned.confidence(0.9, 0.9, 0.0, coef) > learned.confidence(0.9, 0.9, 2.0, coef)


def test_bad_weights_files_are_clear_errors(tmp_path):
    with pytest.raises(CtendoError, match="not found"):
        load_onnx(tmp_path / "none.onnx")
    bogus = tmp_path / "bogus.onnx"
    bogus.write_bytes(b"not a model")
    with pytest.raises(CtendoError, match="not a readable ONNX"):
        load_onnx(bogus)


def test_shipped_weights_find_tips_on_the_projects_renderer(sim):
    det = TipDetector("learned")
    frames = scope_frames(sim, 12, seed=41)
    ok = sum(bool(d.found and np.linalg.norm(d.uv - fr.tip_uv) < 3.0)
             for d, fr in ((det.detect(fr.image), fr) for fr, _ in frames))
    assert ok >= 11
    empty = [sim.render(None, 1.5, np.random.default_rng(k), scope=False).image for k in range(6)]
    assert sum(det.detect(im).found for im in empty) == 0


def test_detector_meta_records_its_calibration():
    det = TipDetector("learned")
    meta = det._impl.meta
    assert len(meta["calibration"]) == 4 and meta["format"] == "ctendo.tipnet/1"
    assert meta["calibration_frames"]["n_frames"] >= 100
    assert load_detect_config().method == "learned"
