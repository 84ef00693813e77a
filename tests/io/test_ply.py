"""PLY headers state frame and units; VTK polydata twins of point-only PLYs round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.io import ply

PTS = np.random.default_rng(1).normal(size=(40, 3)) * 25 + [10.0, -120.0, 30.0]


def _header(path) -> list[str]:
    data = path.read_bytes()
    return data[: data.index(b"end_header")].decode("ascii").splitlines()


@pytest.mark.parametrize("kind", ["cloud", "mesh", "lines"])
def test_every_ply_header_states_frame_and_units(tmp_path, kind):
    p = tmp_path / f"{kind}.ply"
    if kind == "cloud":
        ply.write_point_cloud(p, PTS)
        np.testing.assert_array_equal(ply.read_point_cloud(p), PTS)
    elif kind == "mesh":
        f = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3]])
        ply.write_mesh(p, PTS[:4], f)
        v, f2 = ply.read_mesh(p)
        np.testing.assert_array_equal(v, PTS[:4])
        np.testing.assert_array_equal(f2, f)
    else:
        ply.write_line_set(p, PTS)
        q, e = ply.read_line_set(p)
        np.testing.assert_array_equal(q, PTS)
        np.testing.assert_array_equal(e, np.column_stack([np.arange(39), np.arange(1, 40)]))
    head = _header(p)
    assert head[:2] == ["ply", "format binary_little_endian 1.0"]
    for c in ply.HEADER_COMMENTS:
        assert f"comment {c}" in head
    # comments sit before the first element (where every PLY reader accepts them)
    first_element = next(i for i, l in enumerate(head) if l.startswith("element"))
    assert max(head.index(f"comment {c}") for c in ply.HEADER_COMMENTS) < first_element
    comments = ply.read_header_comments(p)
    assert "SPACE=LPS" in comments and "units: mm" in comments
    assert not any("SPACE=RAS" in c for c in comments)  # Slicer would flip x, y
    assert [x.name for x in tmp_path.iterdir()] == [p.name]  # no temporary left


def test_vtk_points_round_trip(tmp_path):
    p = ply.write_vtk_points(tmp_path / "walls.vtk", PTS, what="walls")
    raw = p.read_bytes()
    assert raw.startswith(b"# vtk DataFile Version 4.2\n")
    assert b"\nBINARY\nDATASET POLYDATA\nPOINTS 40 double\n" in raw
    assert b"\nVERTICES 40 80\n" in raw
    d = ply.read_vtk_polydata(p)
    assert "SPACE=LPS" in d["title"] and "mm" in d["title"]
    np.testing.assert_array_equal(d["points"], PTS)
    assert list(d["cells"]) == ["VERTICES"]
    assert [c.tolist() for c in d["cells"]["VERTICES"]] == [[i] for i in range(40)]
    # the exact size: header + 40 x 3 doubles + 40 x (1 + 1) int32 cells
    cells_line = b"\nVERTICES 40 80\n"
    assert len(raw) == raw.index(b"double\n") + 7 + 40 * 24 + len(cells_line) + 80 * 4 + 1


def test_vtk_polyline_round_trip(tmp_path):
    p = ply.write_vtk_polyline(tmp_path / "path.vtk", PTS)
    d = ply.read_vtk_polydata(p)
    np.testing.assert_array_equal(d["points"], PTS)
    assert list(d["cells"]) == ["LINES"]
    (line,) = d["cells"]["LINES"]
    np.testing.assert_array_equal(line, np.arange(40))
    assert b"\nLINES 1 41\n" in p.read_bytes()


def test_vtk_refuses_empty_and_bad_input(tmp_path):
    with pytest.raises(CtendoError, match="0 point"):
        ply.write_vtk_points(tmp_path / "e.vtk", np.zeros((0, 3)))
    with pytest.raises(CtendoError, match="1 point"):
        ply.write_vtk_polyline(tmp_path / "e.vtk", np.zeros((1, 3)))
    with pytest.raises(CtendoError, match="finite"):
        ply.write_vtk_points(tmp_path / "e.vtk", np.array([[0, 0, np.nan]]))
    assert list(tmp_path.iterdir()) == []
    bad = tmp_path / "bad.vtk"
    bad.write_bytes(b"# vtk DataFile Version 4.2\nx\nASCII\nDATASET POLYDATA\n")
    with pytest.raises(CtendoError, match="not a legacy VTK"):
        ply.read_vtk_polydata(bad)
