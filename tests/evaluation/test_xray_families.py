"""The evaluation-only X-ray families: determinism, documented shapes, and that each labelled tip
is really the end of a visible scope (checked from the image alone, without the renderer's
centreline: the shaft's direction is estimated as the darkest direction around the tip)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation.xray_families import FAMILIES, render_family

N_FRAMES = 4
SEED = 7
CT_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "real-ct-abdomen"
SCOPE_FAMILIES = [name for name in FAMILIES if name != "no-scope"]


def _needs_ct(name: str) -> None:
    if name in ("ct-drr", "no-scope") and not CT_DIR.is_dir():
        pytest.skip(f"{CT_DIR} is absent")


@lru_cache(maxsize=1)
def _heads():
    from ctendo_cli.phantom.head import procedural_head

    return [procedural_head(np.random.default_rng(s)) for s in (1, 2)]


def _volumes(name: str):
    return _heads() if name == "head-drr" else None


@lru_cache(maxsize=None)
def _frames(name: str):
    return render_family(name, N_FRAMES, SEED, volumes=_volumes(name))


def _shaft_angle(image: np.ndarray, tip: np.ndarray, width: float) -> float:
    """Direction (rad, u towards v) from the tip to the darkest sector 1-2 widths away."""
    vv, uu = np.mgrid[:image.shape[0], :image.shape[1]]
    d = np.hypot(uu - tip[0], vv - tip[1])
    ring = (d >= width) & (d <= 2 * width)
    n_bins = 36
    ang = np.arctan2(vv - tip[1], uu - tip[0])[ring]
    bins = ((ang + np.pi) / (2 * np.pi) * n_bins).astype(int) % n_bins
    means = np.bincount(bins, image[ring], n_bins) / np.maximum(np.bincount(bins, None, n_bins), 1)
    means[np.bincount(bins, None, n_bins) == 0] = np.inf
    smooth = (means + np.roll(means, 1) + np.roll(means, -1)) / 3
    return -np.pi + (int(np.argmin(smooth)) + 0.5) * 2 * np.pi / n_bins


@pytest.mark.parametrize("name", list(FAMILIES))
def test_deterministic_shapes_and_ranges(name):
    _needs_ct(name)
    frames = _frames(name)
    assert len(frames) == N_FRAMES
    # same seed, same pixels (frame i does not depend on n either: render fewer to check)
    for a, b in zip(frames, render_family(name, 2, SEED, volumes=_volumes(name))):
        assert np.array_equal(a.image, b.image)
        assert np.array_equal(a.tip_uv, b.tip_uv, equal_nan=True)
    assert not np.array_equal(frames[0].image, frames[1].image)
    for f in frames:
        assert f.image.dtype == np.float32 and f.image.ndim == 2
        assert np.isfinite(f.image).all() and f.image.min() >= 0.0 and f.image.max() <= 1.0
        assert f.tip_uv.shape == (2,) and f.tip_uv.dtype == np.float64
        assert f.scope_width_px == pytest.approx(3.0 / f.pixel_mm)
        assert f.has_scope == bool(np.isfinite(f.tip_uv).all())
        assert f.has_scope or np.isnan(f.tip_uv).all()


def test_family_sizes_and_scales():
    assert {f.image.shape for f in _frames("rings")} == {(512, 512)}
    assert all(0.3 <= f.pixel_mm <= 0.42 for f in _frames("rings"))
    assert all(f.image.shape in {(512, 512), (480, 640)} for f in _frames("wires"))
    assert all(0.3 <= f.pixel_mm <= 0.5 for f in _frames("wires"))
    assert [f.scope_width_px for f in _frames("scale-0.25")] == pytest.approx([12.0] * N_FRAMES)
    assert [f.scope_width_px for f in _frames("scale-0.8")] == pytest.approx([3.75] * N_FRAMES)
    _needs_ct("ct-drr")
    drr = _frames("ct-drr")
    assert all(f.image.shape in {(332, 487), (512, 512), (480, 640), (384, 384), (400, 600)}
               and 0.3 <= f.pixel_mm <= 0.5 for f in drr)
    assert not any(f.has_scope for f in _frames("no-scope"))


@pytest.mark.parametrize("name", SCOPE_FAMILIES)
def test_tip_is_the_end_of_a_visible_scope(name):
    _needs_ct(name)
    with_scope = [f for f in _frames(name) if f.has_scope]
    assert len(with_scope) >= 2
    for f in with_scope:
        img, (u, v), w = f.image, f.tip_uv, f.scope_width_px
        h, wd = img.shape
        assert min(u, v, wd - 1 - u, h - 1 - v) >= 20.0
        vv, uu = np.mgrid[:h, :wd]
        d = np.hypot(uu - u, vv - v)
        at_tip = img[d <= max(1.0, w / 4)].mean()
        around = np.median(img[(d >= 2.5 * w) & (d <= 3.5 * w)])
        assert at_tip < around, (name, f.tip_uv)
        ahead = _shaft_angle(img, f.tip_uv, w) + np.pi
        t = np.linspace(0.1, 1.0, 10) * w
        ray_u, ray_v = u + t * np.cos(ahead), v + t * np.sin(ahead)
        beyond = ndimage.map_coordinates(img, [ray_v, ray_u], order=1).mean()
        assert beyond > at_tip, (name, f.tip_uv)


def test_unknown_family_lists_the_names():
    with pytest.raises(CtendoError, match="rings.*no-scope"):
        render_family("nope", 1, 0)


def test_ct_drr_without_the_ct_names_the_folder(tmp_path):
    with pytest.raises(CtendoError, match=str(tmp_path / "real-ct-abdomen")):
        render_family("ct-drr", 1, 0, shared_dir=tmp_path)
