"""Procedural head CT and parallel-beam DRRs (phantom/head.py, phantom/drr.py)."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.io.dicom import CtVolume
from ctendo_cli.phantom.drr import parallel_drr, random_view
from ctendo_cli.phantom.head import procedural_head


@pytest.fixture(scope="module")
def head() -> CtVolume:
    return procedural_head(np.random.default_rng(0))


def _hu_at(vol: CtVolume, p: np.ndarray) -> float:
    inv = np.linalg.inv(vol.ijk_to_lps)
    i, j, k = np.round(inv[:3, :3] @ p + inv[:3, 3]).astype(int)
    return float(vol.hu[k, j, i])


def _lps_of(vol: CtVolume, kji) -> np.ndarray:
    return vol.ijk_to_lps[:3, :3] @ np.asarray(kji, float)[::-1] + vol.ijk_to_lps[:3, 3]


def _pixel(vol: CtVolume, R: np.ndarray, img: np.ndarray, p: np.ndarray, pixel_mm: float):
    """(row, col) of LPS point p in a default-centred DRR."""
    K, J, I = vol.hu.shape
    c = _lps_of(vol, ((K - 1) / 2, (J - 1) / 2, (I - 1) / 2))
    u, v, _ = (p - c) @ R
    H, W = img.shape
    return int(round(v / pixel_mm + (H - 1) / 2)), int(round(u / pixel_mm + (W - 1) / 2))


def test_head_deterministic_per_seed_and_varies_across_seeds():
    a = procedural_head(np.random.default_rng(5), spacing_mm=3.0)
    b = procedural_head(np.random.default_rng(5), spacing_mm=3.0)
    c = procedural_head(np.random.default_rng(6), spacing_mm=3.0)
    assert np.array_equal(a.hu, b.hu) and np.array_equal(a.ijk_to_lps, b.ijk_to_lps)
    assert np.allclose(a.info["nostril_lps"], b.info["nostril_lps"])
    assert a.hu.shape == c.hu.shape
    assert np.mean(np.abs(a.hu - c.hu) > 200) > 0.01
    assert not np.allclose(a.info["maxillary_sinus_lps"], c.info["maxillary_sinus_lps"])


def test_head_geometry_and_hu_ranges(head):
    hu = head.hu
    assert hu.dtype == np.float32 and head.ijk_to_lps.shape == (4, 4)
    assert np.allclose(head.spacing_mm, 1.5)
    extent = np.array(hu.shape[::-1]) * 1.5
    assert np.all(extent > [190, 190, 210]) and np.all(extent < [240, 240, 250])
    assert hu.min() > -1000 - 80 and hu.max() < 3000 + 80  # noise sigma 10
    assert 5 < np.std(hu[:3, :3, :3]) < 15  # air corner: noise only
    assert np.count_nonzero(hu > 1800) > 50  # enamel of the teeth
    tissue = hu[hu > -500]
    assert 20 < np.median(tissue) < 60  # mostly soft tissue / brain
    assert np.mean((tissue > 200) & (tissue < 1700)) > 0.05  # plenty of bone
    assert head.info["procedural_head"] is True


def test_head_cavities_are_air_inside_the_head(head):
    sinus, nostril = head.info["maxillary_sinus_lps"], head.info["nostril_lps"]
    assert sinus.shape == (3,) and nostril.shape == (3,)
    assert sinus[0] > 5 and nostril[0] > 0  # the left (+x) side
    assert nostril[1] < sinus[1] and nostril[2] < sinus[2] + 10  # anterior, low
    for dp in np.array([[0, 0, 0], [3, 0, 0], [-3, 0, 0], [0, 3, 0], [0, -3, 0], [0, 0, 3]]):
        assert _hu_at(head, sinus + dp) < -900
    assert _hu_at(head, nostril) < -800
    # enclosed: going lateral and up from the sinus meets bone, then soft tissue
    lateral = [_hu_at(head, sinus + (t, 0, 0)) for t in np.arange(0, 40, 0.5)]
    assert max(lateral) > 500 and np.median(lateral[-10:]) > -300  # soft tissue or fat
    vertical = [_hu_at(head, sinus + (0, 0, t)) for t in np.arange(0, 30, 0.5)]
    assert max(vertical) > 500  # orbit floor
    # frontal, sphenoid sinuses, ethmoid cells, pharynx: plenty of air inside the head
    tissue = head.hu > -500
    enclosed = np.ones_like(tissue)
    for axis in (1, 2):  # tissue on both sides along y and along x
        fwd = np.maximum.accumulate(tissue, axis=axis)
        bwd = np.flip(np.maximum.accumulate(np.flip(tissue, axis), axis=axis), axis)
        enclosed &= fwd & bwd
    assert np.count_nonzero(enclosed & (head.hu < -900)) * 1.5**3 > 30_000  # > 30 cm^3


def test_head_nostril_reaches_the_left_sinus_through_air(head):
    """nostril -> nasal cavity -> middle meatus -> ostium -> sinus, anterior of the choanae."""
    from scipy import ndimage

    inv = np.linalg.inv(head.ijk_to_lps)
    J = head.hu.shape[1]
    y = head.ijk_to_lps[1, 1] * np.arange(J) + head.ijk_to_lps[1, 3]
    labels, _ = ndimage.label((head.hu < -500) & (y < -12)[None, :, None])
    at = [labels[tuple(np.round(inv[:3, :3] @ head.info[key] + inv[:3, 3]).astype(int)[::-1])]
          for key in ("nostril_lps", "maxillary_sinus_lps")]
    assert at[0] > 0 and at[0] == at[1]


def _water_cube() -> CtVolume:
    hu = np.full((80, 80, 80), -1000.0, np.float32)
    hu[20:60, 20:60, 20:60] = 0.0  # 40 mm of water
    M = np.eye(4)
    M[:3, 3] = (-39.5, -39.5, -39.5)  # centre of the cube at LPS 0
    return CtVolume(hu=hu, ijk_to_lps=M)


@pytest.mark.parametrize("angles, path_mm", [((0, 0, 0), 40.0), ((0, 0, 30), 40.0),
                                             ((20, 0, 0), 40.0 / np.cos(np.deg2rad(20)))])
def test_drr_of_water_cube(angles, path_mm):
    from scipy.spatial.transform import Rotation

    vol = _water_cube()
    R = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    img = parallel_drr(vol, R, pixel_mm=1.0)
    H, W = img.shape
    assert H % 2 == 1 and W % 2 == 1 and W >= 80
    assert img[H // 2, W // 2] == pytest.approx(0.02 * path_mm, rel=0.03)
    assert np.all(img >= 0) and np.isfinite(img).all()
    assert img[H // 2, W // 2 + 32] == 0.0 and img[H // 2 - 32, W // 2] == 0.0


def test_drr_size_and_center():
    vol = _water_cube()
    img = parallel_drr(vol, np.eye(3), pixel_mm=0.5, size_px=(41, 61), center_lps=np.array([15.0, 0, 0]))
    assert img.shape == (41, 61)
    # the cube's edge x = +20 mm is 5 mm = 10 px right of the image centre
    row = img[20]
    assert row[30] == pytest.approx(0.8, rel=0.03) and row[38] == pytest.approx(0.8, rel=0.03)
    assert row[42] == 0.0
    assert parallel_drr(vol, np.eye(3), pixel_mm=1.0, mu_water_per_mm=0.04)[40, 40] == pytest.approx(1.6, rel=0.03)


def test_lateral_drr_of_head(head):
    R = np.column_stack([[0.0, -1, 0], [0.0, 0, -1], [1.0, 0, 0]])  # beam along +x, head up
    img = parallel_drr(head, R, pixel_mm=2.0)
    assert img.dtype == np.float32 and np.isfinite(img).all() and img.min() >= 0
    teeth = _lps_of(head, np.unravel_index(np.argmax(head.hu), head.hu.shape))
    K, J, I = head.hu.shape
    top = _lps_of(head, (K - 1, (J - 1) / 2, (I - 1) / 2))
    col = head.hu[:, J // 2, I // 2]
    vertex = top - (0, 0, 1.5 * (K - 1 - np.flatnonzero(col > 500).max()) + 15)  # under the vault
    at = {name: img[_pixel(head, R, img, p, 2.0)] for name, p in
          (("teeth", teeth), ("vault", vertex), ("sinus", head.info["maxillary_sinus_lps"]))}
    assert at["teeth"] > at["sinus"] and at["vault"] > at["sinus"]
    assert img[0, 0] == 0.0  # air around the head


@pytest.mark.parametrize("kind, axis, max_deg", [("lateral", 0, 15), ("ap", 1, 15),
                                                 ("oblique", 0, 50), ("any", None, None)])
def test_random_view_rotations(kind, axis, max_deg):
    rng = np.random.default_rng(1)
    for _ in range(25):
        R = random_view(rng, kind)
        assert R.shape == (3, 3)
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        if axis is not None:
            assert abs(R[axis, 2]) >= np.cos(np.deg2rad(max_deg)) - 1e-9
    with pytest.raises(ValueError):
        random_view(rng, "sideways")
