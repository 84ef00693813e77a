"""The heat-map method (vision/heatmap.py, heatmap_train.py): its geometry, its training
samples, the weights' round trip and the train-tip-heatmap command."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.config import load_detect_config
from ctendo_cli.vision.heatmap import HeatmapLocator, axis_from_mask, patch_at, resample
from ctendo_cli.vision.numeric import peak_centroid
from ctendo_cli.vision.heatmap_train import frame_samples, outranking_peaks, samples_from, train_heatmap


def _dot(shape, uv, sigma=1.0):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    return np.exp(-((xx - uv[0]) ** 2 + (yy - uv[1]) ** 2) / (2 * sigma ** 2)).astype(np.float32)


def test_peak_centroid_is_sub_pixel():
    uv, peak = peak_centroid(_dot((40, 50), (21.3, 17.6)))
    assert np.allclose(uv, (21.3, 17.6), atol=0.05) and peak > 0.8
    heat = _dot((40, 50), (21.3, 17.6)) + 0.5 * _dot((40, 50), (40.0, 30.0))
    uv, peak = peak_centroid(heat, at=(30, 40))             # a local maximum, not the global one
    assert np.allclose(uv, (40.0, 30.0), atol=0.05) and 0.45 < peak < 0.55


def test_local_peaks_are_the_highest_separate_maxima():
    from ctendo_cli.vision.heatmap import local_peaks

    heat = 0.9 * _dot((60, 80), (10, 12)) + 0.6 * _dot((60, 80), (50, 40)) + 0.3 * _dot((60, 80), (70, 20))
    assert local_peaks(heat, 4) == [(12, 10), (40, 50), (20, 70)]
    assert local_peaks(heat, 2) == [(12, 10), (40, 50)]
    assert local_peaks(heat, 4, floor=0.5) == [(12, 10), (40, 50)]
    assert local_peaks(np.zeros((9, 9), np.float32), 3) == [(0, 0)]    # below the floor: the argmax


def test_resample_and_patch_keep_the_pixel_centre_convention():
    img = 1.0 - _dot((200, 240), (101.0, 77.0), sigma=4.0)
    small = resample(img, 4.0)
    assert small.shape == (50, 60)
    v, u = np.unravel_index(np.argmin(small), small.shape)
    assert abs((u + 0.5) * 4 - 0.5 - 101) <= 2.5 and abs((v + 0.5) * 4 - 0.5 - 77) <= 2.5
    for scale in (0.5, 1.0, 2.0):
        p = patch_at(img, np.array([95.0, 81.0]), scale, 33)  # the dot on a patch pixel
        uv, _ = peak_centroid(1.0 - p, half=3)
        # patch px (i, j) lies at centre + ((i, j) - 16) * scale
        assert np.allclose(np.array([95.0, 81.0]) + (uv - 16) * scale, (101, 77), atol=0.1)


def test_axis_points_from_the_shaft_to_the_tip():
    m = np.zeros((30, 30), bool)
    m[15, 3:20] = True                      # a shaft along +u ending at u = 19
    a = axis_from_mask(m, np.array([19.0, 15.0]), 6.0)
    assert np.allclose(a, (1, 0), atol=1e-6)
    assert np.all(np.isnan(axis_from_mask(m, np.array([2.0, 2.0]), 1.0)))


def _frame(rng, tip=(140.0, 90.0), width=7.0):
    """A dark horizontal tube from the left border to ``tip`` on a noisy grey frame."""
    h, w = 200, 260
    img = np.full((h, w), 0.7, np.float32) + rng.normal(0, 0.02, (h, w)).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    d = np.where(xx <= tip[0], np.abs(yy - tip[1]), np.hypot(xx - tip[0], yy - tip[1]))
    mask = d <= width / 2
    img[mask] = 0.2
    return np.clip(img, 0, 1), mask, np.array(tip), width


def test_frame_samples_label_the_tip_where_it_is_drawn():
    rng = np.random.default_rng(0)
    img, mask, tip, width = _frame(rng)
    for _ in range(10):
        crops, fine = frame_samples(rng, img, mask, tip, width)
        x, y, t = crops[0]                      # the crop around the tip
        assert x.shape == (64, 64) and np.all(np.isfinite(t))
        u, v = np.round(t).astype(int)
        assert y[v, max(u - 1, 0)]                # on the mask just behind the tip ...
        assert not y[v, min(u + 2, 63)]           # ... and off it a scope radius ahead
        xf, yf, tf = fine
        assert xf.shape == (48, 48)
        u, v = np.round(tf).astype(int)
        assert yf[v, u - 2] and not yf[v, min(u + 5, 47)]


def test_frames_without_a_scope_give_no_tip_and_no_fine_patch():
    rng = np.random.default_rng(1)
    img = np.full((100, 120), 0.5, np.float32)
    crops, fine = frame_samples(rng, img, np.zeros(img.shape, bool), np.full(2, np.nan), 7.0)
    assert fine is None and all(np.all(np.isnan(t)) and not y.any() for _, y, t in crops)


def test_hard_examples_are_the_peaks_that_outrank_the_tip():
    peaks = [(10, 10), (50, 20), (30, 31), (5, 60)]            # (v, u), highest first
    assert outranking_peaks(peaks, np.array([32.0, 29.0]), 3.0) == [(10, 10), (20, 50)]
    assert outranking_peaks(peaks, np.array([11.0, 10.0]), 3.0) == []     # the tip the highest
    assert outranking_peaks(peaks, np.array([90.0, 90.0]), 3.0) == [(u, v) for v, u in peaks]
    assert outranking_peaks(peaks, np.full(2, np.nan), 3.0) == [(u, v) for v, u in peaks]


def test_trained_weights_round_trip_and_detect(tmp_path):
    rng = np.random.default_rng(2)
    frames = [_frame(rng, tip=(rng.uniform(60, 200), rng.uniform(40, 160))) for _ in range(12)]
    s = samples_from(frames, rng)
    out = tmp_path / "hm.pt"
    train_heatmap(s, out, epochs=1, seed=0, max_steps=2, meta={"note": "test"})
    loc = HeatmapLocator.load(out)
    assert loc.meta["note"] == "test" and loc.coarse_scope_px == 2.0
    t = loc.locate(frames[0][0], 7.0)
    assert t.tip_uv.shape == (2,) and 0.0 <= t.confidence <= 1.0 and t.mask.ndim == 2

    from ctendo_cli.vision.detector import TipDetector

    det = TipDetector("heatmap", config=load_detect_config({"heatmap_weights": str(out)}))
    r = det.detect(frames[0][0])
    assert r.time_s > 0 and r.uv.shape == (2,) and r.found == (r.confidence >= load_detect_config().heatmap_min_confidence)


def test_bad_weights_are_a_clear_error(tmp_path):
    with pytest.raises(CtendoError, match="not found"):
        HeatmapLocator.load(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"format": "ctendo.tip_heatmap/1", "coarse": {}}, bad)
    with pytest.raises(CtendoError, match="cannot load tip heat-map weights"):
        HeatmapLocator.load(bad)


def test_train_tip_heatmap_command(tmp_path):
    out = tmp_path / "hm.pt"
    args = [sys.executable, "-m", "ctendo_cli.cli.main", "train-tip-heatmap", "--out", str(out),
            "--generator-frames", "6", "--generator-heads", "1", "--n-frames", "4", "--phantom-seeds", "",
            "--synthetic-seeds", "200", "--epochs", "1", "--max-steps", "1", "--cache-dir", str(tmp_path / "cache")]
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    loc = HeatmapLocator.load(out)
    assert loc.meta["generator_frames"] == 6 and loc.meta["n_frames"] == 4 and loc.meta["generator_version"] >= 2
    cached = sorted(p.name for p in (tmp_path / "cache").iterdir())
    # the generator's version in the key: a cache drawn by an older generator is not reused
    from ctendo_cli.phantom.xray_random import GENERATOR_VERSION

    assert len(cached) == 2 and cached[0].startswith(f"generator-v{GENERATOR_VERSION}-6-")
    assert cached[1].startswith("simulator-4-")
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)   # the second run reads them
    assert r.returncode == 0 and r.stderr.count("samples from") == 2, r.stderr
    # the fine net again, on the coarse net's peaks in fresh frames
    fine = tmp_path / "fine.pt"
    r = subprocess.run([*args[:5], str(fine), *args[6:], "--coarse-from", str(out), "--mine-frames", "3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    loc2 = HeatmapLocator.load(fine)
    assert loc2.candidates == 4 and loc2.meta["mine_frames"] == 3
    coarse = [torch.load(p, weights_only=True)["coarse"]["state_dict"] for p in (out, fine)]
    assert all(torch.equal(a, b) for a, b in zip(coarse[0].values(), coarse[1].values()))
    assert set(torch.load(fine, weights_only=True)["onnx"]) == {"coarse", "fine"}
    # both nets on from an earlier file, the coarse one with its hard examples on fresh frames
    again = tmp_path / "again.pt"
    r = subprocess.run([*args[:5], str(again), *args[6:], "--init", str(fine), "--hard-frames", "3",
                        "--mine-frames", "3", "--fine-epochs", "1", "--lr", "1e-3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "coarse crops on 3 frames" in r.stderr, r.stderr
    meta = HeatmapLocator.load(again).meta
    assert meta["init"] == str(fine) and meta["hard_frames"] == 3 and meta["lr"] == 1e-3
    nets = [torch.load(p, weights_only=True) for p in (fine, again)]
    for key in ("coarse", "fine"):   # one step on from the earlier nets' kernels: moved, but not far
        a, b = (n[key]["state_dict"] for n in nets)
        diff = [float((a[k] - b[k]).abs().max()) for k in a if a[k].ndim == 4]
        assert 0 < max(diff) < 1e-2
    r = subprocess.run([*args[:5], str(again), "--init", str(tmp_path / "none.pt")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "weights not found" in r.stderr
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "train-tip-heatmap", "--out", str(out),
                        "--background-ct", str(tmp_path / "nope")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "CT not found" in r.stderr


def test_isotonic_fit_is_monotone_and_exact_on_sorted_data():
    from ctendo_cli.vision.heatmap_calibrate import calibration_table, isotonic

    x = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    y = np.array([0.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    kx, ky = isotonic(x, y)
    assert np.all(np.diff(ky) >= 0) and np.all(np.diff(kx) > 0)
    assert np.allclose(ky, [0.0, 0.5, 1.0]) and np.allclose(kx, [0.1, 0.25, 0.5])
    rng = np.random.default_rng(0)
    peaks = rng.uniform(0, 1, 2000)
    t = calibration_table(peaks, rng.uniform(0, 1, 2000) < peaks)   # P(correct | peak) = peak
    assert np.allclose(np.interp([0.2, 0.5, 0.8], t["peak"], t["p"]), [0.2, 0.5, 0.8], atol=0.08)
    with pytest.raises(CtendoError, match="at least"):
        calibration_table(peaks[:10], peaks[:10] > 0.5)


def test_calibrate_command_stores_a_table_the_locator_uses(tmp_path):
    rng = np.random.default_rng(3)
    frames = [_frame(rng, tip=(rng.uniform(60, 200), rng.uniform(40, 160))) for _ in range(8)]
    out = tmp_path / "hm.pt"
    train_heatmap(samples_from(frames, rng), out, epochs=1, seed=0, max_steps=1)
    assert HeatmapLocator.load(out).calibration is None
    # labelled frames as simulate xray writes them
    from ctendo_cli.io.artifacts import XRAY_FRAMES, write_npz

    n = 60
    imgs = np.stack([frames[k % 8][0] for k in range(n)])
    tips = np.stack([frames[k % 8][2] for k in range(n)])
    npz = tmp_path / "frames.npz"
    write_npz(npz, XRAY_FRAMES, {"images": imgs, "tip_uv": tips, "has_scope": np.ones(n, bool),
                                 "masks": np.stack([frames[k % 8][1] for k in range(n)]),
                                 "centerlines_base": np.zeros((n, 2, 3))}, meta={"pixel_mm_at_iso": 0.42})
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "calibrate-tip-heatmap", "--weights", str(out),
                        "--frames", str(npz)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    loc = HeatmapLocator.load(out)
    x, p = loc.calibration
    assert np.all(np.diff(p) >= 0) and 0.0 <= p.min() and p.max() <= 1.0
    assert loc.confidence(float(x[0]) - 1.0) == p[0]
    # the tube-path model is fitted and used: the located tip carries its path and measures
    from ctendo_cli.vision.tube_path import FEATURES

    assert loc.path_model is not None and loc.path_model.shape == (len(FEATURES) + 2,)
    t = loc.locate(frames[0][0], 7.0)
    assert t.path is not None and t.path.shape[1] == 2 and set(t.features) == set(FEATURES)
    assert 0.0 <= t.confidence <= 1.0
    assert loc.locate(frames[0][0], 7.0, path_model=False).path is None
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "calibrate-tip-heatmap", "--weights", str(out),
                        "--frames", str(npz), "--no-path-model", "--candidates", "3"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    again = HeatmapLocator.load(out)
    assert again.path_model is None and again.candidates == 3       # the number the table was fitted with
    assert again.coarse.engine == "onnxruntime"                      # the graphs written beside the table
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "calibrate-tip-heatmap", "--weights",
                        str(tmp_path / "none.pt")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "not found" in r.stderr


def test_shipped_weights_find_the_tip_on_simulated_frames(sim):
    from ctendo_cli.vision.detector import detect_tip
    from ctendo_cli.vision.heatmap import DEFAULT_HEATMAP_WEIGHTS
    from tests.vision.conftest import scope_frames

    assert DEFAULT_HEATMAP_WEIGHTS.stat().st_size <= 5 * 2 ** 20           # the 5 MB
    loc = HeatmapLocator.load()
    assert loc.calibration is not None and loc.candidates == 4
    errs = []
    for fr, _ in scope_frames(sim, 8, seed=31):
        d = detect_tip(fr.image, method="heatmap")
        errs.append(np.linalg.norm(d.uv - fr.tip_uv) if d.found else np.inf)
        assert d.found == (d.confidence >= load_detect_config().heatmap_min_confidence)
    errs = np.array(errs)
    assert np.mean(errs <= 3.0) >= 0.75 and np.median(errs) < 1.0


def test_simulator_calibration_frames_carry_truth_and_width(sim):
    from ctendo_cli.vision.heatmap_train import simulator_frames

    out = list(simulator_frames([("head", sim)], 12, seed=3, radius_mm=1.5))
    assert len(out) == 12
    for img, tip, width in out:
        assert img.dtype == np.float32 and 0.0 <= img.min() and img.max() <= 1.0
        assert tip.shape == (2,) and (np.all(np.isfinite(tip)) or np.all(np.isnan(tip)))
        assert width == pytest.approx(3.0 / sim.carm.pixel_mm_at_iso)
    assert sum(np.all(np.isfinite(t)) for _, t, _ in out) >= 8          # a tenth without a scope, on average


def test_the_coarse_input_is_bounded_where_the_frame_is_wide_in_scope_widths():
    seen = []

    def coarse(x):            # a stand-in net: records its input, no peaks
        seen.append(x.shape[-2:])
        return np.zeros((1, 2, *x.shape[-2:]), np.float32)

    image = np.zeros((512, 512), np.float32)
    free = HeatmapLocator(coarse, coarse)
    _, _, s = free.coarse_maps(image, 3.75)          # 0.8 mm/px: the scope 3.75 px wide
    assert seen[-1] == (273, 273) and s[0] == pytest.approx(512 / 273)
    bounded = HeatmapLocator(coarse, coarse, coarse_max_px=240)
    _, _, s = bounded.coarse_maps(image, 3.75)
    assert seen[-1] == (240, 240) and s[0] == pytest.approx(512 / 240)
    bounded.coarse_maps(image, 7.0)                  # within the bound: the nets' own scale
    assert seen[-1] == (146, 146)
    from ctendo_cli.config import OptionValueError

    with pytest.raises(OptionValueError, match="heatmap_coarse_max_px"):
        load_detect_config({"heatmap_coarse_max_px": -1})


def test_a_bounded_coarse_input_still_finds_the_tip(sim):
    from ctendo_cli.vision.detector import detect_tip
    from tests.vision.conftest import scope_frames

    # the scope ~7 px wide: 100 px squared puts it ~1.4 px wide at the coarse input, the
    # narrowest the nets were trained on (heatmap_train.SCALE_JITTER)
    cfg = load_detect_config({"heatmap_coarse_max_px": 100})
    errs = []
    for fr, _ in scope_frames(sim, 6, seed=31):
        d = detect_tip(fr.image, method="heatmap", config=cfg)
        errs.append(np.linalg.norm(d.uv - fr.tip_uv))
    assert np.median(errs) < 1.5
