import json

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.planning.path_io import PlannedPath, load_path, save_path


def _planned(n=12):
    lm = {"nostril": np.array([1.0, 2.0, 3.0]), "ostium": np.array([5.0, 30.0, 4.0]),
          "target": np.array([20.0, 40.0, 10.0])}
    T = frames.plane_frame(lm["nostril"], lm["ostium"], lm["target"])
    xy = np.column_stack([np.linspace(0, 40, n), np.sin(np.linspace(0, 3, n))])
    lps = frames.apply(T, np.column_stack([xy, np.zeros(n)]))
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return PlannedPath(waypoints_lps=lps, waypoints_plane=xy, ct_from_plane=T, landmarks_lps=lm,
                       arc_length_mm=arc, clearance_mm=np.full(n, 2.5), required_clearance_mm=2.0,
                       d_o_mm=0.5, scope_radius_mm=1.5, length_mm=float(arc[-1]),
                       min_clearance_mm=2.4, planner="rrtconnect", seed=3,
                       curvature_per_mm=np.linspace(0, 0.1, n), time_s=0.01,
                       max_curvature_per_mm=0.0785,
                       curvature_exceeded=np.linspace(0, 0.1, n) > 0.0785, ostium_index=5,
                       details={"segments": ["nostril->ostium", "ostium->target"]})


def test_path_json_round_trip(tmp_path):
    p = _planned()
    save_path(tmp_path / "path.json", p)
    q = load_path(tmp_path / "path.json")
    for name in ("waypoints_lps", "waypoints_plane", "ct_from_plane", "arc_length_mm",
                 "clearance_mm", "curvature_per_mm", "curvature_exceeded"):
        np.testing.assert_allclose(getattr(q, name), getattr(p, name))
    for k in p.landmarks_lps:
        np.testing.assert_allclose(q.landmarks_lps[k], p.landmarks_lps[k])
    assert (q.planner, q.seed, q.ostium_index) == ("rrtconnect", 3, 5)
    assert q.required_clearance_mm == 2.0 and q.max_curvature_per_mm == pytest.approx(0.0785)
    assert q.details["segments"] == ["nostril->ostium", "ostium->target"]


def test_inconsistent_plane_and_lps_waypoints_are_rejected(tmp_path):
    save_path(tmp_path / "path.json", _planned())
    doc = json.loads((tmp_path / "path.json").read_text())
    doc["waypoints_plane"][3][1] += 1.0
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(CtendoError, match="disagree"):
        load_path(tmp_path / "bad.json")
    doc["waypoints_plane"] = doc["waypoints_plane"][:-1]
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(CtendoError, match="waypoints_plane: expected shape"):
        load_path(tmp_path / "bad.json")
