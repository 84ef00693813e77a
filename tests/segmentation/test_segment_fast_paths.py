"""The speed-ups of segment-ct give the plain whole-grid results (same values, same masks)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ctendo_cli.segmentation.airway import _block_reduce, _close
from ctendo_cli.segmentation.distance import signed_distance_mm


def _plain_sdf(mask, sp):
    h = float(np.min(sp))
    d_in = ndimage.distance_transform_edt(mask, sampling=sp)
    d_out = ndimage.distance_transform_edt(~mask, sampling=sp)
    return np.where(mask, d_in - h / 2, h / 2 - d_out)


def test_sdf_matches_whole_grid_transforms():
    rng = np.random.default_rng(3)
    for t in range(25):
        shape = tuple(int(v) for v in rng.integers(3, 24, 3))
        sp = rng.uniform(0.3, 1.2, 3)
        if t % 3 == 0:  # a blob off-centre (box well inside the grid)
            kk, jj, ii = np.indices(shape)
            c = rng.uniform(0, 1, 3) * np.array(shape)
            m = ((kk - c[0]) ** 2 + (jj - c[1]) ** 2 + (ii - c[2]) ** 2) < rng.uniform(2, 40)
        elif t % 3 == 1:  # a slab touching two grid faces
            m = np.zeros(shape, bool)
            m[:, : shape[1] // 2, :] = True
        else:
            m = rng.random(shape) < rng.uniform(0.05, 0.95)
        if not m.any() or m.all():
            continue
        got = signed_distance_mm(m, sp)
        assert got.dtype == np.float32 and got.shape == m.shape
        np.testing.assert_allclose(got, _plain_sdf(m, sp), atol=1e-5)


def test_block_max_and_fmin_match_a_loop_with_nan():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(10, 11, 13)).astype(np.float32)
    a[3, 4, 5] = np.nan
    a[9, 10, 12] = np.nan
    f = np.array([3, 4, 5])
    for op, red in ((np.maximum, np.max), (np.fmin, np.nanmin)):
        ref = np.array([[[red(a[x * 3:x * 3 + 3, y * 4:y * 4 + 4, z * 5:z * 5 + 5])
                          for z in range(3)] for y in range(3)] for x in range(4)])
        np.testing.assert_array_equal(_block_reduce(a, f, op), ref)


def test_boxed_closing_equals_whole_grid_closing():
    rng = np.random.default_rng(1)
    sp = np.array([0.7, 0.5, 0.6])
    for t in range(6):
        tissue = np.zeros((40, 44, 36), bool)
        lo = rng.integers(0, 20, 3)
        sub = rng.random((14, 16, 12)) < 0.6
        tissue[lo[0]:lo[0] + 14, lo[1]:lo[1] + 16, lo[2]:lo[2] + 12] = sub
        if t == 5:
            tissue[0, :, :] = True  # reaching the grid border
        r = 2.0
        dil = ndimage.distance_transform_edt(~tissue, sampling=sp) <= r
        ref = ndimage.distance_transform_edt(dil, sampling=sp) > r
        np.testing.assert_array_equal(_close(tissue, r, sp), ref)
