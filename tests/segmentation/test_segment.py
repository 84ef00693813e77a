"""segment-ct against the phantom's truth: Dice, connectivity, SDF, outputs, errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from ctendo_cli.cli.main import run
from ctendo_cli.io.artifacts import CAVITY, SEGMENT_REPORT, read_json, read_npz
from ctendo_cli.io.dicom import read_ct
from ctendo_cli.io.ply import read_mesh, read_point_cloud
from ctendo_cli.phantom.route_check import check_route
from ctendo_cli.segmentation.airway import segment_cavity
from ctendo_cli.segmentation.sdf import SignedDistanceField
from ctendo_cli.segmentation.stage import read_cavity_full_mask


def _dice(a, b):
    return 2 * (a & b).sum() / (a.sum() + b.sum())


def test_cli_outputs_match_truth(seg_phantom, segmented):
    _, ph = seg_phantom
    out = segmented
    cav = read_npz(out / "cavity.npz", CAVITY)
    labels = ph.anatomy.labels
    truth = labels == 1
    full = read_cavity_full_mask(cav)
    assert _dice(full, truth) >= 0.95
    # outside air stays out (a sliver at the nostril mouth, where the skin is ambiguous)
    assert (full & (labels == 0)).sum() <= 0.005 * full.sum()
    rep = read_json(out / "segment.json", SEGMENT_REPORT)
    assert rep["landmarks_in_cavity"] == {"nostril": True, "ostium": True, "target": True}
    assert rep["volumes_ml"]["sinus"] == pytest.approx(
        ph.anatomy.volumes_ml()["cavity"] - rep["volumes_ml"]["nasal_passage"]
        - rep["volumes_ml"]["ostium_region"], abs=0.5)
    # signed distance: scipy EDT of the truth on the same grid, within one voxel in the body
    h = ph.anatomy.spacing_mm
    off, shp = cav["crop_offset_kji"], cav["mask"].shape
    sl = tuple(slice(int(o), int(o) + s) for o, s in zip(off, shp))
    tm = truth[sl]
    ref = ndimage.distance_transform_edt(tm, sampling=h) - ndimage.distance_transform_edt(~tm, sampling=h)
    body = labels[sl] != 0
    err = np.abs(cav["sdf_mm"] - ref)[body]
    assert np.mean(err <= h + 1e-6) >= 0.995
    assert np.median(err) <= h / 2 + 1e-6
    # the planar route survives segmentation (what the planner relies on)
    chk = check_route(cav["mask"], cav["ijk_to_lps"], h, ph.anatomy.landmarks_lps,
                      required_clearance_mm=2.5, sdf_mm=cav["sdf_mm"])
    assert chk.ok, chk.reasons
    # wall points lie on the zero level; the mesh is in the same place
    walls = read_point_cloud(out / "walls.ply")
    f = SignedDistanceField.from_cavity(cav)
    assert np.max(np.abs(f.distance(walls))) <= h * 0.5 + 1e-4
    v, faces = read_mesh(out / "cavity_mesh.ply")
    assert len(faces) > 1000 and np.percentile(np.abs(f.distance(v)), 95) <= h


def test_without_landmarks_largest_airway_and_nifti(seg_phantom, tmp_path):
    nib = pytest.importorskip("nibabel")
    src, ph = seg_phantom
    ct = read_ct(src / "ct")
    with_seed = segment_cavity(ct.hu, ct.ijk_to_lps, nostril_lps=ph.anatomy.landmarks_lps["nostril"])
    without = segment_cavity(ct.hu, ct.ijk_to_lps)
    assert np.array_equal(with_seed.full_mask(), without.full_mask())
    # the same volume as NIfTI (RAS affine) gives the same cavity
    ras_from_ijk = np.diag([-1.0, -1.0, 1.0, 1.0]) @ ct.ijk_to_lps
    p = tmp_path / "ct.nii.gz"
    nib.save(nib.Nifti1Image(np.transpose(ct.hu, (2, 1, 0)), ras_from_ijk), str(p))
    ct2 = read_ct(p)
    np.testing.assert_allclose(ct2.ijk_to_lps, ct.ijk_to_lps, atol=1e-4)
    again = segment_cavity(ct2.hu, ct2.ijk_to_lps, nostril_lps=ph.anatomy.landmarks_lps["nostril"])
    assert np.array_equal(again.full_mask(), with_seed.full_mask())


def test_blocked_ostium_leaves_the_sinus_out(tmp_path, capsys):
    out = tmp_path / "ph"
    with pytest.raises(SystemExit) as e:
        run(["--quiet", "phantom", "--seed", "1", "--spacing", "1.0", "--block-ostium",
             "--out-dir", str(out)])
    assert e.value.code == 0
    with pytest.raises(SystemExit) as e:
        run(["--quiet", "segment-ct", str(out / "ct"), "--landmarks",
             str(out / "landmarks.mrk.json"), "--out-dir", str(tmp_path / "seg")])
    assert e.value.code == 0
    assert "target landmark is not inside the segmented cavity" in capsys.readouterr().err
    rep = read_json(tmp_path / "seg" / "segment.json", SEGMENT_REPORT)
    assert rep["landmarks_in_cavity"]["target"] is False


def test_seed_in_tissue_is_an_error(seg_phantom, tmp_path, capsys):
    from ctendo_cli.io.slicer import write_fiducials
    src, ph = seg_phantom
    lab = ph.anatomy.labels
    dist = ndimage.distance_transform_edt(lab != 1, sampling=ph.anatomy.spacing_mm)
    dist[lab != 2] = 0
    dist[dist > 8.0] = 0  # tissue near the airway, inside the crop
    k, j, i = np.unravel_index(np.argmax(dist), lab.shape)
    p = ph.anatomy.ijk_to_lps @ [i, j, k, 1.0]
    assert dist[k, j, i] > 3.0
    lm = tmp_path / "bad.mrk.json"
    write_fiducials(lm, {"nostril": p[:3]})
    out = tmp_path / "seg"
    with pytest.raises(SystemExit) as e:
        run(["segment-ct", str(src / "ct"), "--landmarks", str(lm), "--out-dir", str(out)])
    assert e.value.code == 1
    assert "nostril landmark is not in the air cavity" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())


def test_ten_seeds_dice_and_ostium_connected():
    """Seeds 0-9 at a coarse 1.0 mm grid (the full-resolution figures: bench_segment.py --accuracy)."""
    from ctendo_cli.phantom.ct_phantom import load_phantom_config, make_phantom
    cfg = load_phantom_config({"spacing_mm": 1.0, "ostium_diameter_mm": (6.8, 7.0),
                               "max_attempts": 40})
    for seed in range(10):
        ph = make_phantom(seed, cfg)
        lm = ph.anatomy.landmarks_lps
        c = segment_cavity(ph.hu, ph.anatomy.ijk_to_lps, nostril_lps=lm["nostril"],
                           landmarks_lps=lm)
        assert _dice(c.full_mask(), ph.anatomy.labels == 1) >= 0.95, seed
        assert c.info["landmarks_in_cavity"] == {"nostril": True, "ostium": True,
                                                 "target": True}, seed


def test_block_reductions_match_a_loop():
    from ctendo_cli.segmentation.airway import _block_all, _block_any
    m = np.random.default_rng(0).random((10, 11, 13)) < 0.9
    f = np.array([3, 4, 5])
    for fn, red in ((_block_all, np.all), (_block_any, np.any)):
        ref = np.array([[[red(m[a * 3:a * 3 + 3, b * 4:b * 4 + 4, c * 5:c * 5 + 5])
                          for c in range(3)] for b in range(3)] for a in range(4)])
        assert np.array_equal(fn(m, f), ref)
