"""segment-ct writes walls.vtk (the wall points as vertices, visible in Slicer) beside walls.ply."""

from __future__ import annotations

import numpy as np

from ctendo_cli.io.artifacts import SEGMENT_REPORT, read_json
from ctendo_cli.io.ply import (HEADER_COMMENTS, read_header_comments, read_point_cloud,
                               read_vtk_polydata)


def test_walls_vtk_holds_the_wall_points(segmented):
    out = segmented
    walls = read_point_cloud(out / "walls.ply")
    d = read_vtk_polydata(out / "walls.vtk")
    np.testing.assert_array_equal(d["points"], walls)
    assert len(d["cells"]["VERTICES"]) == len(walls)
    assert "SPACE=LPS" in d["title"]
    for name in ("walls.ply", "cavity_mesh.ply"):
        assert set(HEADER_COMMENTS) <= set(read_header_comments(out / name))
    rep = read_json(out / "segment.json", SEGMENT_REPORT)
    assert rep["n_wall_points"] == len(walls)
    assert "walls.vtk" in rep["manifest"]["outputs"]
    assert sorted(x.name for x in out.iterdir()) == [
        "cavity.npz", "cavity_mesh.ply", "segment.json", "walls.ply", "walls.vtk"]
