"""plan writes path.vtk (the polyline Slicer shows as a model) beside path.ply."""

from __future__ import annotations

import numpy as np

from ctendo_cli.io.ply import HEADER_COMMENTS, read_header_comments, read_vtk_polydata
from ctendo_cli.planning.path_io import load_path


def test_plan_writes_path_vtk_polyline(cavity_case, run_cli, tmp_path):
    cavity, landmarks, _, _ = cavity_case
    out = tmp_path / "plan" / "path.json"
    r = run_cli("plan", cavity, "--landmarks", landmarks, "--out", out, "--seed", "3",
                "--planner", "rrt")
    assert r.exit_code == 0, r.output
    p = load_path(out)
    d = read_vtk_polydata(tmp_path / "plan" / "path.vtk")
    np.testing.assert_array_equal(d["points"], p.waypoints_lps)
    (line,) = d["cells"]["LINES"]
    np.testing.assert_array_equal(line, np.arange(p.n))
    assert "SPACE=LPS" in d["title"]
    assert set(HEADER_COMMENTS) <= set(read_header_comments(tmp_path / "plan" / "path.ply"))
    assert sorted(x.name for x in out.parent.iterdir()) == [
        "path.json", "path.mrk.json", "path.ply", "path.vtk"]
