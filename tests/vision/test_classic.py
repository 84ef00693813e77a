"""The classic tip detector on frames drawn here: a dark tube with a hemispherical end."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.vision.classic import detect_classic, tip_from_mask
from ctendo_cli.vision.config import ClassicConfig
from ctendo_cli.vision.preprocess import normalise_image

WIDTH = 7.0  # px: the scope's projected diameter


def _centreline(tip, heading_deg: float, shaft_px: float, bend_deg: float, bend_px: float):
    """(n, 2) u, v from far outside the frame to ``tip``: a straight shaft, then a circular bend."""
    n = 40
    turn = np.deg2rad(np.linspace(0.0, bend_deg, n))
    head = np.deg2rad(heading_deg) + turn
    step = bend_px / (n - 1)
    bend = np.cumsum(np.column_stack([np.cos(head), np.sin(head)]) * step, axis=0)
    bend = np.vstack([[0.0, 0.0], bend[:-1]])
    start = -shaft_px * np.array([np.cos(head[0]), np.sin(head[0])])
    pts = np.vstack([start, bend])
    return pts - pts[-1] + np.asarray(tip, float)


def _chord(shape, line, radius):
    """The tube's chord (px) at every pixel: capsules along the polyline (hemispherical ends)."""
    vv, uu = np.mgrid[: shape[0], : shape[1]].astype(float)
    p = np.stack([uu, vv], axis=-1)[..., None, :]
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=-1)
    return 2.0 * np.sqrt(np.clip(radius**2 - d**2, 0.0, None))


def _frame(shape=(256, 256), tip=(150.0, 120.0), *, heading=10.0, bend=60.0, noise=0.01,
           ring=False, seed=0, scope=True):
    """A normalised frame, the tip (u, v) and the scope's mask."""
    rng = np.random.default_rng(seed)
    h, w = shape
    vv, uu = np.mgrid[:h, :w].astype(float)
    line_integral = 0.4 + 0.3 * np.exp(-(((uu - 0.6 * w) / (0.5 * w)) ** 2 + ((vv - 0.4 * h) / (0.6 * h)) ** 2))
    chord = np.zeros(shape)
    line = _centreline(tip, heading, 400.0, bend, 60.0)
    if scope:
        chord = _chord(shape, line, WIDTH / 2)
        line_integral += 0.25 * chord  # mu 0.25 / px: ~1.75 across the shaft's axis
    if ring:  # a thin dark ring (0.3 widths thick) crossing the shaft 4 widths behind the tip
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        at = lambda x: np.array([np.interp(x, s, line[:, 0]), np.interp(x, s, line[:, 1])])
        p, q = at(s[-1] - 4.0 * WIDTH), at(s[-1] - 3.0 * WIDTH)
        tangent = (q - p) / np.linalg.norm(q - p)
        c, sn = np.cos(0.5), np.sin(0.5)  # the ring's centre 30 deg off the shaft's line
        centre = p - 35.0 * np.array([c * tangent[0] - sn * tangent[1], sn * tangent[0] + c * tangent[1]])
        line_integral += 0.6 * (np.abs(np.hypot(uu - centre[0], vv - centre[1]) - 35.0) < 0.15 * WIDTH)
    image = np.exp(-line_integral) + rng.normal(0.0, noise, shape)
    return normalise_image(image.astype(np.float32)), np.asarray(tip, float), chord > 0


@pytest.fixture(scope="module")
def cfg() -> ClassicConfig:
    return ClassicConfig()


def test_tip_found_within_a_pixel(cfg):
    img, tip, _ = _frame()
    det = detect_classic(img, width_px=WIDTH, config=cfg)
    assert det.found, det.reason
    assert np.hypot(*(det.uv - tip)) < 1.0
    assert 0.5 <= det.confidence <= 1.0 and det.time_s > 0.0
    # the axis points toward the tip: the scope's last bend ends heading 10 + 60 deg
    assert det.axis @ np.array([np.cos(np.deg2rad(70.0)), np.sin(np.deg2rad(70.0))]) > 0.9


@pytest.mark.parametrize("k", range(4))
@pytest.mark.parametrize("flip", [False, True])
def test_rotated_and_flipped(cfg, k, flip):
    img, tip, _ = _frame(seed=k)
    h, w = img.shape
    u, v = tip
    if flip:
        img, u = img[:, ::-1], w - 1 - u
    for _ in range(k):  # np.rot90: (row, col) -> (w - 1 - col, row)
        img, (u, v), (h, w) = np.rot90(img), (v, w - 1 - u), (w, h)
    det = detect_classic(np.ascontiguousarray(img), width_px=WIDTH, config=cfg)
    assert det.found, det.reason
    assert np.hypot(det.uv[0] - u, det.uv[1] - v) < 1.0


def test_thin_ring_across_the_shaft(cfg):
    img, tip, _ = _frame(ring=True, seed=3)
    det = detect_classic(img, width_px=WIDTH, config=cfg)
    assert det.found, det.reason
    assert np.hypot(*(det.uv - tip)) < 1.0


def test_non_square_frame_and_small_crop(cfg):
    img, tip, _ = _frame(shape=(200, 300), tip=(200.0, 110.0), heading=-5.0, bend=-50.0, seed=4)
    det = detect_classic(img, width_px=WIDTH, config=cfg)
    assert det.found and np.hypot(*(det.uv - tip)) < 1.0
    crop = np.ascontiguousarray(img[110 - 64:110 + 64, 200 - 64:200 + 64])
    det = detect_classic(crop, width_px=WIDTH, config=cfg)
    assert det.found and np.hypot(*(det.uv - (tip - [136.0, 46.0]))) < 1.0


def test_prior_does_not_move_a_clear_tip(cfg):
    img, tip, _ = _frame(seed=5)
    det = detect_classic(img, width_px=WIDTH, config=cfg, prior_uv=tip + [3.0, -2.0])
    assert det.found and np.hypot(*(det.uv - tip)) < 1.0


def test_blank_and_noise_frames_find_nothing(cfg):
    blank = normalise_image(np.full((256, 256), 0.7, np.float32))
    det = detect_classic(blank, width_px=WIDTH, config=cfg)
    assert not det.found and det.reason
    for seed in range(3):
        noise = normalise_image(np.random.default_rng(seed).normal(0.5, 0.05, (256, 256)).astype(np.float32))
        det = detect_classic(noise, width_px=WIDTH, config=cfg)
        assert not det.found, (seed, det)
    img, _, _ = _frame(scope=False, seed=6)
    assert not detect_classic(img, width_px=WIDTH, config=cfg).found


def test_tip_from_the_true_mask(cfg):
    img, tip, mask = _frame(seed=7)
    det = tip_from_mask(img, mask, width_px=WIDTH, config=cfg)
    assert det.found, det.reason
    assert np.hypot(*(det.uv - tip)) < 1.0
    # a half-resolution probability map works the same way
    small = mask.reshape(128, 2, 128, 2).mean(axis=(1, 3))
    det = tip_from_mask(img, small, width_px=WIDTH, config=cfg)
    assert det.found and np.hypot(*(det.uv - tip)) < 1.0
    assert not tip_from_mask(img, np.zeros_like(mask), width_px=WIDTH, config=cfg).found
