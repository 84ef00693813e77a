"""Frame files other tools write: PNG, TIFF (pages, 16-bit, float), JPEG, colour as grey, and
clear errors for files that are not images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ctendo_cli.cli.main import run_captured
from ctendo_cli.errors import CtendoError
from ctendo_cli.vision.frames_io import read_frames


def _ramp(dtype, k: int = 0) -> np.ndarray:
    """A 48 x 64 image of ``dtype`` whose every pixel differs (k shifts it)."""
    a = (np.arange(48 * 64).reshape(48, 64) * 7 + 1000 * k) % 4000
    return a.astype(dtype)


def test_tiff_pages_are_frames_at_their_bit_depth(tmp_path):
    p = tmp_path / "grab.tif"
    pages = [_ramp(np.uint16, k) for k in range(3)]
    assert cv2.imwritemulti(str(p), pages)
    frames = read_frames(p)
    assert [f.source for f in frames] == ["grab.tif[0]", "grab.tif[1]", "grab.tif[2]"]
    assert [f.index for f in frames] == [0, 1, 2] and all(f.pixel is None for f in frames)
    for f, page in zip(frames, pages):
        assert f.image.dtype == np.uint16 and np.array_equal(f.image, page)


def test_float_tiff_and_single_page_tiff(tmp_path):
    drr = (_ramp(np.float32) / 4000.0 * 3.5).astype(np.float32)   # line integrals, as a DRR tool writes
    p = tmp_path / "drr.tiff"
    assert cv2.imwrite(str(p), drr)
    (f,) = read_frames(p)
    assert f.index is None and f.image.dtype == np.float32 and np.array_equal(f.image, drr)


def test_colour_and_jpeg_read_as_grey(tmp_path):
    grey = _ramp(np.uint8)
    bgr = np.dstack([grey, grey, grey])
    cv2.imwrite(str(tmp_path / "a.png"), bgr)
    cv2.imwrite(str(tmp_path / "b.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 100])
    cv2.imwrite(str(tmp_path / "c.tif"), np.dstack([bgr, np.full_like(grey, 255)]))  # with alpha
    frames = read_frames(tmp_path)                                  # a folder: name order
    assert [f.source for f in frames] == ["a.png", "b.jpg", "c.tif"]
    assert all(f.image.shape == grey.shape for f in frames)
    assert np.array_equal(frames[0].image, grey) and np.array_equal(frames[2].image, grey)
    assert np.abs(frames[1].image.astype(int) - grey).max() <= 8   # JPEG is lossy


def test_broken_image_files_are_errors_naming_them(tmp_path):
    for name, what in (("x.tif", "TIFF"), ("x.jpg", "JPEG"), ("x.png", "PNG")):
        p = tmp_path / name
        p.write_bytes(b"not an image at all")
        with pytest.raises(CtendoError, match=f"not a readable {what} image") as e:
            read_frames(p)
        assert name in str(e.value)
    small = tmp_path / "small.tif"
    cv2.imwrite(str(small), np.zeros((16, 16), np.uint8))
    with pytest.raises(CtendoError, match="smaller than 32x32"):
        read_frames(small)
    mixed = tmp_path / "mixed.tif"
    cv2.imwritemulti(str(mixed), [np.zeros((40, 40), np.uint8), np.zeros((50, 40), np.uint8)])
    with pytest.raises(CtendoError, match="pages differ in size"):
        read_frames(mixed)
    (tmp_path / "x.bmp").write_bytes(b"BM")
    with pytest.raises(CtendoError, match="use PNG, TIFF, JPEG"):
        read_frames(tmp_path / "x.bmp")


def test_detect_tip_reads_a_tiff_stack(tmp_path):
    """A 16-bit, two-page TIFF of a dark tube from the left border through the command: the
    tip where the tube ends, in both pages."""
    import json

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:200, 0:260]
    pages, tips = [], [(140.0, 90.0), (170.0, 120.0)]
    for u, v in tips:
        img = np.full((200, 260), 0.7) + rng.normal(0, 0.02, (200, 260))
        img[np.where(xx <= u, np.abs(yy - v), np.hypot(xx - u, yy - v)) <= 3.5] = 0.2
        pages.append(np.round(np.clip(img, 0, 1) * 60000).astype(np.uint16))
    p = tmp_path / "frames.tif"
    assert cv2.imwritemulti(str(p), pages)
    out = tmp_path / "tips.json"
    code, err = run_captured(["detect-tip", str(p), "--out", str(out), "--method", "classic", "--pixel-mm", "0.42"])
    assert code == 0, err
    rows = json.loads(out.read_text())["frames"]
    assert [r["source"] for r in rows] == ["frames.tif[0]", "frames.tif[1]"]
    for r, (u, v) in zip(rows, tips):
        # the tip is the hemispherical end cap's centre, (u, v) here
        assert r["found"] and np.hypot(r["u"] - u, r["v"] - v) <= 1.5, r
