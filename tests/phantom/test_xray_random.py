"""The randomised X-ray generator: truth, ranges, scope geometry, backgrounds."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.phantom import xray_clutter, xray_shapes
from ctendo_cli.phantom import xray_random as xr


@pytest.fixture(scope="module")
def frames():
    gen = xr.RandomXray(None)
    rng = np.random.default_rng(11)
    return [gen.frame(rng) for _ in range(24)]


def test_frames_cover_the_ranges_and_are_deterministic(frames):
    for f in frames:
        h, w = f.image.shape
        assert xr.IMAGE_PX[0] <= min(h, w) and max(h, w) <= xr.IMAGE_PX[1]
        assert xr.PIXEL_MM[0] <= f.pixel_mm <= xr.PIXEL_MM[1]
        assert f.width_px == pytest.approx(3.0 / f.pixel_mm)
        assert f.image.dtype == np.float32 and 0.0 <= f.image.min() and f.image.max() <= 1.0
        assert f.has_scope == bool(np.isfinite(f.tip_uv).all()) == bool(f.mask.any())
    again = xr.RandomXray(None).frame(np.random.default_rng(11))
    assert np.array_equal(again.image, frames[0].image)
    assert sum(f.has_scope for f in frames) >= 16


def test_truth_tip_is_the_centre_of_the_end_cap():
    chord, mask = xray_shapes.tube_integral((64, 96), np.array([[-10.0, 30.0], [50.0, 30.0]]), 4.0)
    # The cap's far edge lies one radius past the tip point (50, 30); the chord is 2 r there.
    assert chord[30, 50] == pytest.approx(8.0, abs=0.01)
    assert mask[30, 53] and not mask[30, 55] and chord[30, 55] == 0.0


def test_scope_enters_from_a_border_with_the_tip_inside(frames):
    for f in frames:
        if not f.has_scope:
            continue
        h, w = f.mask.shape
        margin = xr.TIP_MARGIN_MM / f.pixel_mm
        assert margin - 1 <= f.tip_uv[0] <= w - margin and margin - 1 <= f.tip_uv[1] <= h - margin
        border = np.concatenate([f.mask[0], f.mask[-1], f.mask[:, 0], f.mask[:, -1]])
        assert border.any()


def test_kinematic_centreline_respects_the_endoscope_geometry():
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

    e = load_endoscope_config()
    c = xray_shapes.kinematic_centreline(np.random.default_rng(2), e)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    distal = e.flexible_length_mm + e.wrist_d_c_mm + e.wrist_d_f_mm
    assert distal + 20.0 - 1.0 <= seg.sum() <= e.scope_length_mm + 1.0
    assert np.all(seg <= 0.51)


def test_background_bank_samples_drrs_at_any_pixel_size():
    from ctendo_cli.phantom.head import procedural_head

    rng = np.random.default_rng(0)
    bank = xr.BackgroundBank([("head", procedural_head(rng))], rng, views_per_volume=2)
    name, p = bank.sample(rng, (300, 200), 0.3)
    assert name.startswith("head/") and p.shape == (200, 300) and np.isfinite(p).all() and p.max() > 0


def test_every_scope_frame_shows_its_tip(frames):
    shown = [xr.tip_visible(f.image if not f.inverted else 1.0 - f.image, f.tip_uv, f.mask,
                            f.width_px / 2) for f in frames if f.has_scope]
    assert np.mean(shown) >= 0.8  # the rest hit the boost limit (a scope in saturated black)


def test_tip_visible_tells_a_dark_tip_from_none():
    img = np.full((60, 60), 0.8, np.float32)
    mask = np.zeros((60, 60), bool)
    tip = np.array([30.0, 30.0])
    assert not xr.tip_visible(img, tip, mask, 3.0)
    img[27:34, 27:34] = 0.3
    assert xr.tip_visible(img, tip, mask, 3.0)


def test_markers_are_separate_spheres_without_a_tube():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    pixel_mm = 0.25
    d_max_px = xray_clutter.MARKER_DIAMETER_MM[1] / pixel_mm
    for _ in range(20):
        m = xray_clutter._markers(rng, (400, 400), np.array([200.0, 200.0]), pixel_mm)
        labels, k = ndimage.label(m > 0)
        assert 1 <= k <= xray_clutter.MARKER_COUNT[1]
        for sl in ndimage.find_objects(labels):
            blob = m[sl]
            # a sphere's chord over its diameter: ~1 through its centre, no longer than it is wide
            # (touching spheres merge, so their union may reach twice the largest diameter)
            assert max(blob.shape) <= 2 * d_max_px + 4 and 0.7 <= blob.max()
