import json

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.io import ply, slicer


def test_fiducials_round_trip_lps(tmp_path):
    pts = {"nostril": np.array([1.0, -2.0, 3.5]), "ostium": np.array([20.0, 30.0, 4.0])}
    p = slicer.write_fiducials(tmp_path / "lm.mrk.json", pts)
    doc = json.loads(p.read_text())
    assert doc["@schema"].endswith("markups-schema-v1.0.3.json#")
    m = doc["markups"][0]
    assert m["type"] == "Fiducial" and m["coordinateSystem"] == "LPS"
    assert all(cp["positionStatus"] == "defined" for cp in m["controlPoints"])
    back = slicer.read_labelled_points(p)
    assert list(back) == ["nostril", "ostium"]
    np.testing.assert_array_equal(back["ostium"], pts["ostium"])


def test_ras_markups_are_converted_to_lps(tmp_path):
    doc = slicer.markups_document("Fiducial", "lm", ["target"], np.array([[10.0, 20.0, 30.0]]))
    doc["markups"][0]["coordinateSystem"] = "RAS"
    f = tmp_path / "ras.mrk.json"
    f.write_text(json.dumps(doc))
    np.testing.assert_array_equal(slicer.read_labelled_points(f)["target"], [-10.0, -20.0, 30.0])


def test_markups_errors(tmp_path):
    f = tmp_path / "x.mrk.json"
    f.write_text("{}")
    with pytest.raises(CtendoError, match="not a Slicer Markups"):
        slicer.read_markups(f)
    doc = slicer.markups_document("Fiducial", "lm", ["a", "a"], np.zeros((2, 3)))
    f.write_text(json.dumps(doc))
    with pytest.raises(CtendoError, match="more than once"):
        slicer.read_labelled_points(f)
    doc = slicer.markups_document("Fiducial", "lm", ["a"], np.zeros((1, 3)))
    doc["markups"][0]["coordinateUnits"] = "m"
    f.write_text(json.dumps(doc))
    with pytest.raises(CtendoError, match="not supported"):
        slicer.read_markups(f)


def test_curve_round_trip(tmp_path):
    pts = np.cumsum(np.random.default_rng(0).normal(size=(30, 3)), axis=0)
    p = slicer.write_curve(tmp_path / "path.mrk.json", pts)
    (m,) = slicer.read_markups(p)
    assert m["type"] == "Curve" and m["labels"][0] == "wp-0"
    np.testing.assert_allclose(m["points_lps"], pts)


def test_itk_tfm_stores_the_resampling_direction(tmp_path):
    a_from_b = frames.random_rigid(np.random.default_rng(4))
    p = slicer.write_itk_tfm(tmp_path / "a_from_b.tfm", a_from_b)
    text = p.read_text()
    assert text.startswith("#Insight Transform File V1.0")
    params = np.array(next(l for l in text.splitlines() if l.startswith("Parameters:")).split()[1:],
                      dtype=float)
    b_from_a = frames.invert(a_from_b)
    np.testing.assert_allclose(params[:9], b_from_a[:3, :3].ravel(), atol=1e-15)
    np.testing.assert_allclose(params[9:], b_from_a[:3, 3], atol=1e-12)
    np.testing.assert_allclose(slicer.read_itk_tfm(p), a_from_b, atol=1e-12)


def test_itk_tfm_with_centre(tmp_path):
    R = frames.rot_z(0.3)[:3, :3]
    c, t = np.array([5.0, 6.0, 7.0]), np.array([1.0, 2.0, 3.0])
    f = tmp_path / "c.tfm"
    f.write_text("#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
                 f"Parameters: {' '.join(map(str, [*R.ravel(), *t]))}\nFixedParameters: 5 6 7\n")
    resample = frames.make_transform(R, t + c - R @ c)
    np.testing.assert_allclose(slicer.read_itk_tfm(f), np.linalg.inv(resample), atol=1e-12)


def test_ply_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3)) * 10
    ply.write_point_cloud(tmp_path / "walls.ply", pts)
    np.testing.assert_allclose(ply.read_point_cloud(tmp_path / "walls.ply"), pts)
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    ply.write_mesh(tmp_path / "m.ply", v, f)
    v2, f2 = ply.read_mesh(tmp_path / "m.ply")
    np.testing.assert_allclose(v2, v)
    np.testing.assert_array_equal(f2, f)
    ply.write_line_set(tmp_path / "path.ply", pts[:5])
    p3, e3 = ply.read_line_set(tmp_path / "path.ply")
    np.testing.assert_allclose(p3, pts[:5])
    np.testing.assert_array_equal(e3, [[0, 1], [1, 2], [2, 3], [3, 4]])
    assert "comment Created by Open3D" in (tmp_path / "walls.ply").read_bytes()[:200].decode("latin1")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["m.ply", "path.ply", "walls.ply"]


def test_ply_refuses_empty(tmp_path):
    with pytest.raises(CtendoError, match="empty"):
        ply.write_point_cloud(tmp_path / "e.ply", np.zeros((0, 3)))
    assert list(tmp_path.iterdir()) == []
