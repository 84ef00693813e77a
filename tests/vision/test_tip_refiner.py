"""The learned method's tip refiner: patches, training, weights, and how the detector uses it."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision import (
    classic, config, detector, learned, preprocess, tip_refiner, tip_refiner_train, unet)
from tests.vision.conftest import scope_frames


def test_crop_patch_inside_at_the_border_and_outside():
    img = np.arange(100 * 120, dtype=np.float32).reshape(100, 120)
    p, o = tip_refiner.crop_patch(img, np.array([50.4, 40.6]), 8)
    assert p.shape == (8, 8) and tuple(o) == (46.0, 37.0)
    np.testing.assert_array_equal(p, img[37:45, 46:54])
    p, o = tip_refiner.crop_patch(img, np.array([1.0, 98.0]), 8)  # edge-padded beyond the frame
    assert p.shape == (8, 8) and tuple(o) == (-3.0, 94.0)
    np.testing.assert_array_equal(p[0, 3:], img[94, 0:5])
    np.testing.assert_array_equal(p[:, 0], np.r_[img[94:100, 0], img[99, 0], img[99, 0]])
    p, _ = tip_refiner.crop_patch(img, np.array([500.0, -300.0]), 8)  # wholly outside
    assert p.shape == (8, 8) and np.all(p == img[0, 119])


def test_training_set_loop_and_weights_round_trip(sim, tmp_path):
    X, T = tip_refiner_train.refiner_training_set([("t", sim)], 12, seed=3, no_scope_fraction=0.25)
    P = tip_refiner_train.TRAIN_PATCH_PX
    assert X.shape[1:] == (P, P) and X.dtype == np.float16 and T.shape == (len(X), 2)
    has = np.isfinite(T[:, 0])
    assert has.any() and (~has).any()
    # A patch with the tip holds it within the training offset of its centre ...
    assert np.all(np.abs(T[has] - P // 2) <= tip_refiner_train.TRAIN_OFFSET_PX + 1)
    # ... and the tip pixel is darker than the patch's median (it lies on the scope).
    r, c = np.round(T[has][0][::-1]).astype(int)
    assert X[has][0][r, c] < np.median(X[has][0])
    model, rep = tip_refiner_train.train_refiner(X, T, epochs=4, batch=8, seed=0, threads=1,
                                                 channels=(4, 8, 8), crop_px=48)
    assert len(rep.losses) == 4 and rep.losses[-1] < rep.losses[0]
    path = tip_refiner_train.save_refiner(model, tmp_path / "r.pt", meta={"test": True})
    ref = tip_refiner.TipRefiner.load(path)
    uv, peak = ref.locate(X[0].astype(np.float32), np.array([40.0, 40.0]))
    assert uv.shape == (2,) and np.all(np.isfinite(uv)) and 0.0 <= peak <= 1.0
    # A U-Net file is not a refiner file, and the reverse.
    with pytest.raises(CtendoError, match="cannot load tip refiner"):
        tip_refiner.TipRefiner.load(unet.DEFAULT_WEIGHTS)
    with pytest.raises(CtendoError, match="cannot load tip U-Net"):
        learned.LearnedSegmenter.load(path)
    with pytest.raises(CtendoError, match="not found"):
        tip_refiner.TipRefiner.load(tmp_path / "missing.pt")


def test_shipped_refiner_finds_the_tip_from_off_centre(sim):
    assert tip_refiner.DEFAULT_REFINER_WEIGHTS.is_file()
    total = unet.DEFAULT_WEIGHTS.stat().st_size + tip_refiner.DEFAULT_REFINER_WEIGHTS.stat().st_size
    assert total <= 5 * 1024 * 1024  # the learned method's weights together
    ref = tip_refiner.TipRefiner.load()
    rng = np.random.default_rng(0)
    errs, peaks = [], []
    for fr, _ in scope_frames(sim, 8, seed=21):
        img = preprocess.normalise_image(fr.image)
        uv, peak = ref.locate(img, fr.tip_uv + rng.uniform(-12, 12, 2))
        errs.append(np.linalg.norm(uv - fr.tip_uv))
        peaks.append(peak)
    assert np.median(errs) < 1.0 and np.mean(np.array(errs) <= 3.0) >= 0.85
    assert np.median(peaks) > 0.5
    # No tip in a frame without the scope: a low peak.
    img = preprocess.normalise_image(sim.render(None, 1.5, rng, scope=False).image)
    assert ref.locate(img, np.array([256.0, 256.0]))[1] < 0.5


class _Hinting:
    """The skeleton method's segmenter with a stand-in refiner that points at a fixed pixel."""

    name = "hinting"

    def __init__(self, hint):
        self.inner = classic.ClassicSegmenter(config.load_detect_config())
        self.hint = hint
        self.calls = 0

    def segment(self, image):
        m = self.inner.segment(image)
        self.last_blurred = getattr(self.inner, "last_blurred", None)
        return m

    def locate_tip(self, image, near_uv):
        self.calls += 1
        return None if self.hint is None else (np.array(self.hint, dtype=float), 1.0)


def test_detector_takes_a_confident_refiner_tip_that_disagrees(sim):
    (fr, _), = scope_frames(sim, 1, seed=11)
    plain = detector.TipDetector("skeleton").detect(fr.image)
    assert plain.found and np.linalg.norm(plain.uv - fr.tip_uv) < 1.0
    # No hint: the profile's tip, unchanged.
    seg = _Hinting(None)
    d = detector.TipDetector(seg).detect(fr.image)
    assert seg.calls >= 1 and np.allclose(d.uv, plain.uv)
    # A hint 2 px off: within the guard, the profile's tip stays.
    d = detector.TipDetector(_Hinting(plain.uv - 2.0 * plain.axis)).detect(fr.image)
    assert np.allclose(d.uv, plain.uv)
    # A hint 8 px back along the scope: the tip moves there (with less confidence).
    back = plain.uv - 8.0 * plain.axis
    d = detector.TipDetector(_Hinting(back)).detect(fr.image)
    assert d.found and np.linalg.norm(d.uv - back) <= detector.HINT_GUARD_PX
    assert d.confidence <= plain.confidence
    # A hint ahead of the path's end, as the scope runs on: taken; one off to the side: not.
    ahead = plain.uv + 20.0 * plain.axis
    d = detector.TipDetector(_Hinting(ahead)).detect(fr.image)
    assert d.found and np.allclose(d.uv, ahead)
    aside = plain.uv + 20.0 * np.array([-plain.axis[1], plain.axis[0]])
    d = detector.TipDetector(_Hinting(aside)).detect(fr.image)
    assert np.allclose(d.uv, plain.uv)


def test_a_sure_refiner_tip_overrides_the_profiles_rejection(sim):
    (fr, _), = scope_frames(sim, 1, seed=11)
    cfg = config.load_detect_config({"min_contrast_snr": 1e6})  # every profile tip is "too faint"
    plain = detector.TipDetector("skeleton", config=cfg).detect(fr.image)
    assert not plain.found and "low contrast" in plain.reason
    seg = _Hinting(fr.tip_uv)
    seg.inner = classic.ClassicSegmenter(cfg)
    d = detector.TipDetector(seg, config=cfg).detect(fr.image)
    assert d.found and np.allclose(d.uv, fr.tip_uv) and d.confidence == 0.5


def test_ahead_of_path():
    path = np.column_stack([np.arange(0.0, 50.0), np.full(50, 10.0)])  # along +u, ends at (49, 10)
    assert detector._ahead_of_path(path, np.array([69.0, 10.0]))
    assert detector._ahead_of_path(path, np.array([69.0, 25.0]))  # bending on: 15 px off at 20 px
    assert not detector._ahead_of_path(path, np.array([69.0, 28.0]))
    assert not detector._ahead_of_path(path, np.array([45.0, 10.0]))  # behind the end
    assert not detector._ahead_of_path(path, np.array([49.0 + detector.HINT_AHEAD_PX + 1, 10.0]))


def test_train_tip_refiner_cli(tmp_path):
    out = tmp_path / "ref.pt"
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "train-tip-refiner", "--out", str(out),
                        "--n-frames", "8", "--epochs", "1", "--max-steps", "2", "--no-mine",
                        "--phantom-seeds", "", "--synthetic-seeds", "201", "--threads", "1"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert tip_refiner.TipRefiner.load(out).patch_px == tip_refiner.PATCH_PX
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "train-tip-refiner", "--out",
                        str(tmp_path / "ref.txt"), "--n-frames", "8"], capture_output=True, text=True)
    assert r.returncode != 0 and ".pt" in (r.stderr + r.stdout)
    for cmd in ("train-tip", "train-tip-refiner"):  # both commands: no phantom to train on
        r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", cmd, "--out", str(out),
                            "--phantom-seeds", "", "--synthetic-seeds", ""], capture_output=True, text=True)
        assert r.returncode != 0 and "at least one phantom" in (r.stderr + r.stdout)


def test_tip_past_the_end_cut():
    det = detector.TipDetector("skeleton")
    skeleton_path = np.column_stack([np.arange(0.0, 200.0), np.full(200, 100.0)])
    cut = skeleton_path[:150]
    img = np.zeros((256, 256), np.float32)
    at = lambda uv, peak: (lambda image, near: (np.array(uv, dtype=float), peak))  # noqa: E731
    uv, axis = det._tip_past_cut(img, cut, skeleton_path, at([190.0, 101.0], 0.99))
    assert np.allclose(uv, [190.0, 101.0]) and np.allclose(axis, [1.0, 0.0])
    assert det._tip_past_cut(img, cut, skeleton_path, at([190.0, 101.0], 0.9)) is None  # not sure
    assert det._tip_past_cut(img, cut, skeleton_path, at([190.0, 130.0], 0.99)) is None  # off it
    assert det._tip_past_cut(img, cut, skeleton_path, at([152.0, 100.0], 0.99)) is None  # the cut's end
    assert det._tip_past_cut(img, skeleton_path, skeleton_path, at([190.0, 100.0], 0.99)) is None
