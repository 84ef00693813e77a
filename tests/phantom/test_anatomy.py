"""The synthetic sinonasal phantom: files, geometry, ranges, determinism, route guarantee."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.cli.main import run
from ctendo_cli.io.artifacts import PHANTOM_REPORT, TRUTH, read_json, read_npz
from ctendo_cli.io.dicom import read_ct
from ctendo_cli.io.slicer import read_labelled_points
from ctendo_cli.phantom.anatomy import CAVITY, OUTSIDE, build_anatomy
from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
from ctendo_cli.phantom.ct_phantom_io import save_phantom
from ctendo_cli.segmentation.distance import signed_distance_mm
from ctendo_cli.segmentation.sdf import SignedDistanceField


def _voxel(ijk_to_lps, p):
    ijk = np.linalg.inv(ijk_to_lps) @ np.append(p, 1.0)
    return tuple(np.rint(ijk[:3]).astype(int)[::-1])


def test_outputs_geometry_and_intensities(small_phantom):
    out, ph, _ = small_phantom
    ct = read_ct(out / "ct")
    truth = read_npz(out / "truth.npz", TRUTH)
    labels = truth["labels"]
    assert ct.hu.shape == labels.shape
    np.testing.assert_allclose(ct.ijk_to_lps, truth["ijk_to_lps"], atol=1e-5)
    assert ct.info["series_uid"].startswith("2.25.")
    # stored values round the HU: the series reproduces the synthesised image
    assert np.max(np.abs(ct.hu - ph.hu)) <= 0.5 + 1e-3
    air = ct.hu[labels == CAVITY].mean()
    soft = np.median(ct.hu[labels == 2])
    bone = np.median(ct.hu[labels == 3])
    assert air < -900 and 20 < soft < 60 and 300 < bone < 1200
    lm = read_labelled_points(out / "landmarks.mrk.json")
    assert set(lm) == {"nostril", "ostium", "target"}
    for name, p in lm.items():
        assert labels[_voxel(ct.ijk_to_lps, p)] == CAVITY, name
    rep = read_json(out / "phantom.json", PHANTOM_REPORT)
    assert rep["seed"] == 3 and rep["route_check"]["ok"]
    # outside air is in front (-y) of the face and touches the anterior border
    assert np.all(labels[:, 0, :] == OUTSIDE)


def test_adult_ranges_and_route_for_ten_seeds():
    sinus, length, widths = [], [], []
    for seed in range(10):
        a = build_anatomy(seed, spacing_mm=1.0, ostium_diameter_mm=(6.8, 7.0), max_attempts=40)
        p = a.params
        assert a.check is not None and a.check.ok, (seed, a.check)
        assert a.check.bottleneck_clearance_mm >= 2.5
        assert a.check.nostril_clearance_mm >= 3.0 and a.check.target_clearance_mm >= 5.0
        assert 10.0 <= p.sinus_volume_ml <= 20.0
        assert 22 <= 2 * p.sinus_ax <= 28 and 30 <= 2 * p.sinus_ay <= 38
        assert 28 <= 2 * p.sinus_az <= 36
        assert 70.0 <= p.choana_y <= 80.0
        assert 2.0 <= p.it_meatus <= 4.0 and 2.0 <= p.it_gap_septum <= 4.0
        sinus.append(p.sinus_volume_ml)
        length.append(p.choana_y)
        widths.append(p.ostium_diameter)
    assert len(set(np.round(sinus, 6))) == 10  # ten different anatomies


def test_route_check_fails_when_the_ostium_is_blocked():
    a = build_anatomy(1, spacing_mm=1.0, block_ostium=True)
    lab = a.labels
    from scipy import ndimage
    comp, _ = ndimage.label(lab == CAVITY)
    n = comp[_voxel(a.ijk_to_lps, a.landmarks_lps["nostril"])]
    t = comp[_voxel(a.ijk_to_lps, a.landmarks_lps["target"])]
    assert n > 0 and t > 0 and n != t  # sinus air no longer reachable
    assert lab[_voxel(a.ijk_to_lps, a.landmarks_lps["ostium"])] == 4
    from ctendo_cli.phantom.route_check import check_route
    chk = check_route(lab, a.ijk_to_lps, 1.0, a.landmarks_lps, required_clearance_mm=2.5)
    assert not chk.ok and any("no planar route" in r for r in chk.reasons)


def test_same_seed_same_bytes_different_seed_differs(tmp_path):
    cfg = load_phantom_config({"spacing_mm": 1.0, "ostium_diameter_mm": (7.0, 7.0)})
    a, b, c = make_phantom(5, cfg), make_phantom(5, cfg), make_phantom(6, cfg)
    assert np.array_equal(a.anatomy.labels, b.anatomy.labels)
    assert np.array_equal(a.hu, b.hu)
    assert not np.array_equal(a.anatomy.labels, c.anatomy.labels)
    save_phantom(tmp_path / "a", a, seed=5, config=cfg)
    save_phantom(tmp_path / "b", b, seed=5, config=cfg)
    fa = sorted((tmp_path / "a" / "ct").iterdir())
    fb = sorted((tmp_path / "b" / "ct").iterdir())
    assert [f.name for f in fa] == [f.name for f in fb]
    assert all(x.read_bytes() == y.read_bytes() for x, y in zip(fa, fb))
    for name in ("landmarks.mrk.json", "phantom.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_signed_distance_convention():
    m = np.zeros((9, 9, 9), bool)
    m[2:7, 2:7, 2:7] = True
    sdf = signed_distance_mm(m, (0.5, 0.5, 0.5))
    assert sdf[4, 4, 4] == pytest.approx(3 * 0.5 - 0.25)   # 3 voxels to the wall voxel
    assert sdf[2, 4, 4] == pytest.approx(0.25) and sdf[1, 4, 4] == pytest.approx(-0.25)
    f = SignedDistanceField(sdf, np.diag([0.5, 0.5, 0.5, 1.0]))
    # the zero level sits at the voxel face between index 1 and 2 (x = 0.75 mm)
    assert f.distance(np.array([2.0, 2.0, 0.75]))[0] == pytest.approx(0.0, abs=1e-6)


def test_cli_phantom_and_too_small_grid(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        run(["phantom", "--seed", "2", "--spacing", "1.0", "--size", "40", "40", "40",
             "--out-dir", str(tmp_path / "x")])
    assert e.value.code == 1
    assert "smaller than the anatomy" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() or not any((tmp_path / "x").iterdir())
    with pytest.raises(SystemExit) as e:
        run(["--quiet", "phantom", "--seed", "2", "--spacing", "1.0", "--ostium-diameter", "7",
             "--polyps", "2", "--out-dir", str(tmp_path / "ok")])
    assert e.value.code == 0
    rep = read_json(tmp_path / "ok" / "phantom.json", PHANTOM_REPORT)
    assert rep["ostium_diameter_mm"] == 7.0 and len(rep["params"]["polyps"]) == 2
    assert rep["volumes_ml"]["polyp"] > 0
