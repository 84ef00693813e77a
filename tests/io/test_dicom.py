"""DICOM / NIfTI reading: geometry round trips, and every bad series case via segment-ct."""

from __future__ import annotations

import shutil

import numpy as np
import pydicom
import pytest

from ctendo_cli.cli.main import run
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.dicom import read_ct, write_ct_series

SHAPE = (6, 10, 12)  # k, j, i


def _oblique_grid() -> np.ndarray:
    from ctendo_cli import frames
    R = frames.rot_z(0.3)[:3, :3] @ frames.rot_x(0.2)[:3, :3]
    M = np.eye(4)
    M[:3, :3] = R @ np.diag([0.7, 0.8, 1.5])
    M[:3, 3] = [-20.0, 35.0, 10.0]
    return M


def _series(folder, *, uid_seed="t", M=None, **kw):
    rng = np.random.default_rng(0)
    hu = rng.integers(-1000, 1500, size=SHAPE).astype(np.float32)
    M = _oblique_grid() if M is None else M
    write_ct_series(folder, hu, M, uid_seed=uid_seed, **kw)
    return hu, M


def test_round_trip_oblique_per_slice_rescale_sorted_by_position(tmp_path):
    d = tmp_path / "s"
    hu, M = _series(d, rescale_intercept=np.array([-1024, -1000, -1024, -900, -1024, -1024.0]),
                    rescale_slope=np.array([1, 1, 2, 1, 1, 1.0]))
    # file names and InstanceNumbers must not decide the order
    files = sorted(d.iterdir())
    for n, f in enumerate(files):
        ds = pydicom.dcmread(f)
        ds.InstanceNumber = 100 - n
        ds.save_as(f)
        f.rename(d / f"z{(n * 7) % len(files):03d}_{n}.dcm")
    ct = read_ct(d)
    np.testing.assert_allclose(ct.ijk_to_lps, M, atol=1e-5)
    expect = hu.copy()
    expect[2] = np.rint((hu[2] + 1024) / 2) * 2 - 1024  # slope 2 quantises
    np.testing.assert_allclose(ct.hu, expect, atol=1e-3)
    assert ct.info["per_slice_rescale"]


def test_nifti_ras_to_lps(tmp_path):
    nib = pytest.importorskip("nibabel")
    data = np.arange(4 * 5 * 6, dtype=np.float32).reshape(4, 5, 6)  # (i, j, k)
    affine = np.array([[0.5, 0, 0, 10], [0, 0.6, 0, -20], [0, 0, 0.7, 5], [0, 0, 0, 1.0]])
    p = tmp_path / "v.nii.gz"
    nib.save(nib.Nifti1Image(data, affine), str(p))
    ct = read_ct(p)
    assert ct.hu.shape == (6, 5, 4)
    i, j, k = 3, 2, 4
    assert ct.hu[k, j, i] == data[i, j, k]
    ras = affine @ [i, j, k, 1]
    lps = ct.ijk_to_lps @ [i, j, k, 1]
    np.testing.assert_allclose(lps[:3], [-ras[0], -ras[1], ras[2]])


def _expect_error(tmp_path, capsys, ct_dir, fragment, extra=()):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        run(["segment-ct", str(ct_dir), "--out-dir", str(out), *extra])
    err = capsys.readouterr().err
    assert e.value.code == 1, err
    assert fragment in err, err
    assert err.startswith("ctendo: error: ")
    assert not out.exists() or not any(out.iterdir())
    return err


def test_empty_folder(tmp_path, capsys):
    (tmp_path / "e").mkdir()
    _expect_error(tmp_path, capsys, tmp_path / "e", "empty folder")


def test_non_dicom_file(tmp_path, capsys):
    d = tmp_path / "s"
    _series(d)
    (d / "notes.txt").write_text("not an image")
    _expect_error(tmp_path, capsys, d, "not a DICOM file: notes.txt")


def test_missing_slice(tmp_path, capsys):
    d = tmp_path / "s"
    _series(d)
    sorted(d.iterdir())[3].unlink()
    _expect_error(tmp_path, capsys, d, "missing slice(s)")


def test_mixed_sizes(tmp_path, capsys):
    d = tmp_path / "s"
    _series(d)
    f = sorted(d.iterdir())[2]
    ds = pydicom.dcmread(f)
    ds.Rows = 5
    ds.PixelData = np.zeros((5, SHAPE[2]), "<i2").tobytes()
    ds.save_as(f)
    _expect_error(tmp_path, capsys, d, "mixed image sizes")


def test_duplicate_positions(tmp_path, capsys):
    d = tmp_path / "s"
    _series(d)
    f = sorted(d.iterdir())
    ds = pydicom.dcmread(f[2])
    ds.SOPInstanceUID = ds.SOPInstanceUID + ".9"
    ds.save_as(d / "copy.dcm")
    _expect_error(tmp_path, capsys, d, "duplicate slice position")


def test_not_ct(tmp_path, capsys):
    d = tmp_path / "s"
    _series(d, modality="MR")
    _expect_error(tmp_path, capsys, d, "modality MR is not CT")


def test_several_series_listed_and_chosen(tmp_path, capsys):
    d = tmp_path / "s"
    _series(d, uid_seed="a")
    other = tmp_path / "o"
    _series(other, uid_seed="b")
    for f in other.iterdir():
        shutil.move(str(f), d / ("b_" + f.name))
    uids = {str(pydicom.dcmread(f).SeriesInstanceUID) for f in d.iterdir()}
    assert len(uids) == 2
    err = _expect_error(tmp_path, capsys, d, "2 series in this folder; choose one with --series")
    assert all(u in err for u in uids)  # the message names both UIDs, and --series picks one
    err_uids = sorted(uids)
    ct = read_ct(d, series_uid=err_uids[0])
    assert ct.info["series_uid"] == err_uids[0] and ct.hu.shape == SHAPE
    with pytest.raises(CtendoError, match="not in this folder"):
        read_ct(d, series_uid="1.2.3")


def test_localizer_dropped(tmp_path):
    d = tmp_path / "s"
    hu, M = _series(d)
    ds = pydicom.dcmread(sorted(d.iterdir())[0])
    ds.ImageType = ["ORIGINAL", "PRIMARY", "LOCALIZER"]
    ds.SOPInstanceUID = ds.SOPInstanceUID + ".1"
    ds.ImageOrientationPatient = [1, 0, 0, 0, 0, -1]
    ds.save_as(d / "scout.dcm")
    ct = read_ct(d)
    assert ct.info["dropped"]["localizers"] == ["scout.dcm"]
    assert ct.hu.shape == SHAPE


def test_gantry_tilt_rejected(tmp_path, capsys):
    d = tmp_path / "s"
    M = np.eye(4)
    M[:3, :3] = np.diag([0.7, 0.7, 1.0])
    _series(d, M=M)
    for k, f in enumerate(sorted(d.iterdir())):
        ds = pydicom.dcmread(f)
        ipp = np.array(ds.ImagePositionPatient, float)
        ipp[1] += k * np.tan(np.radians(15))  # sheared stack
        ds.ImagePositionPatient = [float(v) for v in ipp]
        ds.GantryDetectorTilt = 15
        ds.save_as(f)
    _expect_error(tmp_path, capsys, d, "gantry tilt")


def test_not_found_and_wrong_file(tmp_path, capsys):
    _expect_error(tmp_path, capsys, tmp_path / "nope", "not found")
    f = tmp_path / "x.txt"
    f.write_text("x")
    _expect_error(tmp_path, capsys, f, "expected a DICOM series folder or a .nii")
