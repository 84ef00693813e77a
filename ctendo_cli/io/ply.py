"""PLY point clouds, meshes and line sets through open3d, in CT-LPS mm; VTK polydata for Slicer.

Every PLY header states its frame and units in ``comment`` lines after open3d's own
(:data:`HEADER_COMMENTS`): ``SPACE=LPS`` is what 3D Slicer's model reader looks for (it
assumes LPS without it, RAS only with ``SPACE=RAS``), the other two say it in words.
open3d's writers return ``False`` instead of raising (missing folder, empty geometry): every
call is checked here. Writes are atomic (temporary file, then rename).

Slicer's PLY reader (vtkPLYReader) keeps faces only, so a point cloud or a line set (PLY
``element edge``) shows nothing there. :func:`write_vtk_points` / :func:`write_vtk_polyline`
write the same points as a legacy VTK polydata file (``.vtk``, binary, one VERTICES cell
per point or one LINES polyline) that Slicer opens as a visible model, LPS via ``SPACE=LPS``
in its title line; :func:`read_vtk_polydata` reads it back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import atomic_path

#: ``comment`` lines every PLY written here carries (frame and units)
HEADER_COMMENTS = ("SPACE=LPS", "frame: LPS (CT patient coordinates)", "units: mm")
_VTK_TITLE = "ctendo {what}: CT patient coordinates, units mm. SPACE=LPS"


def _o3d():
    import open3d as o3d  # heavy: imported where used

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def write_point_cloud(path: str | Path, points: np.ndarray, *, normals: np.ndarray | None = None,
                      colors: np.ndarray | None = None) -> Path:
    """Write points (N, 3) mm, optional normals (N, 3) and colours (N, 3) in [0, 1], binary PLY."""
    o3d = _o3d()
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise CtendoError("refusing to write an empty point cloud", path)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
    return _write(path, o3d.io.write_point_cloud, pc, "point cloud")


def _write(path: str | Path, writer, geometry, what: str) -> Path:
    """Atomically write ``geometry`` with an open3d ``writer``, whose False return is an error."""
    with atomic_path(path) as tmp:
        if not writer(str(tmp), geometry):
            raise CtendoError(f"open3d could not write the {what}", path)
        _add_header_comments(tmp, path)
    return Path(path)


def _add_header_comments(tmp: Path, path: str | Path) -> None:
    """Insert :data:`HEADER_COMMENTS` after the ``format`` line (and open3d's comments)."""
    data = tmp.read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise CtendoError("open3d wrote no PLY header", path)
    lines = data[:end].split(b"\n")
    at = next(i for i, l in enumerate(lines) if l.startswith(b"format")) + 1
    while at < len(lines) and lines[at].startswith(b"comment"):
        at += 1
    lines[at:at] = [f"comment {c}".encode("ascii") for c in HEADER_COMMENTS]
    tmp.write_bytes(b"\n".join(lines) + data[end:])


def read_header_comments(path: str | Path) -> list[str]:
    """The ``comment`` lines of a PLY header, without the keyword."""
    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        raise CtendoError("not a PLY file (no header)", path)
    return [l[len(b"comment "):].decode("latin1").rstrip("\r")
            for l in head[:end].split(b"\n") if l.startswith(b"comment")]


def _reader(path: str | Path):
    """open3d's io module, after checking that ``path`` is a file."""
    if not Path(path).is_file():
        raise CtendoError("file not found", path)
    return _o3d().io


def read_point_cloud(path: str | Path) -> np.ndarray:
    """Points (N, 3) float64 of a PLY point cloud."""
    pc = _reader(path).read_point_cloud(str(path))
    pts = np.asarray(pc.points)
    if len(pts) == 0:
        raise CtendoError("no points in PLY file", path)
    return pts


def write_mesh(path: str | Path, vertices: np.ndarray, faces: np.ndarray, *,
               vertex_normals: np.ndarray | None = None) -> Path:
    """Write a triangle mesh: vertices (V, 3) mm, faces (F, 3) int indices, binary PLY."""
    o3d = _o3d()
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(faces, dtype=np.int32).reshape(-1, 3)
    if len(v) == 0 or len(f) == 0:
        raise CtendoError("refusing to write an empty mesh", path)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    if vertex_normals is not None:
        mesh.vertex_normals = o3d.utility.Vector3dVector(np.asarray(vertex_normals, np.float64))
    else:
        mesh.compute_vertex_normals()
    return _write(path, o3d.io.write_triangle_mesh, mesh, "mesh")


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int) of a PLY triangle mesh."""
    mesh = _reader(path).read_triangle_mesh(str(path))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    if len(v) == 0:
        raise CtendoError("no vertices in PLY file", path)
    return v, f


def write_line_set(path: str | Path, points: np.ndarray, edges: np.ndarray | None = None) -> Path:
    """Write a line set: points (N, 3) mm and edges (E, 2); default edges chain the points."""
    o3d = _o3d()
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 2:
        raise CtendoError("a line set needs at least two points", path)
    if edges is None:
        edges = np.column_stack([np.arange(len(pts) - 1), np.arange(1, len(pts))])
    ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(pts),
                              o3d.utility.Vector2iVector(np.asarray(edges, dtype=np.int32)))
    return _write(path, o3d.io.write_line_set, ls, "line set")


def read_line_set(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) float64, edges (E, 2) int) of a PLY line set."""
    ls = _reader(path).read_line_set(str(path))
    pts, e = np.asarray(ls.points), np.asarray(ls.lines)
    if len(pts) == 0:
        raise CtendoError("no points in PLY line set", path)
    return pts, e


# ----------------------------------------------------------------------------- VTK polydata


def write_vtk_points(path: str | Path, points: np.ndarray, *, what: str = "points") -> Path:
    """Write points (N, 3) mm as legacy VTK polydata with one VERTICES cell per point."""
    pts = _vtk_points(points, 1, path)
    n = len(pts)
    cells = np.column_stack([np.ones(n, dtype=np.int64), np.arange(n)])
    return _write_vtk(path, pts, "VERTICES", n, cells, what)


def write_vtk_polyline(path: str | Path, points: np.ndarray, *, what: str = "path") -> Path:
    """Write points (N, 3) mm as legacy VTK polydata with one LINES cell through them in order."""
    pts = _vtk_points(points, 2, path)
    cells = np.concatenate([[len(pts)], np.arange(len(pts))])
    return _write_vtk(path, pts, "LINES", 1, cells, what)


def _vtk_points(points: np.ndarray, minimum: int, path) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < minimum:
        raise CtendoError(f"refusing to write polydata with {len(pts)} point(s)", path)
    if not np.all(np.isfinite(pts)):
        raise CtendoError("points are not all finite", path)
    return pts


def _write_vtk(path, pts: np.ndarray, kind: str, n_cells: int, cells: np.ndarray,
               what: str) -> Path:
    """Binary legacy VTK 4.2 (what Slicer writes): big-endian double points, int32 cells."""
    if len(pts) > np.iinfo(np.int32).max:
        raise CtendoError("too many points for a legacy VTK file", path)
    title = _VTK_TITLE.format(what=what)[:255]
    cells = np.asarray(cells).ravel()
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(f"# vtk DataFile Version 4.2\n{title}\nBINARY\nDATASET POLYDATA\n"
                 f"POINTS {len(pts)} double\n".encode("ascii"))
        fh.write(pts.astype(">f8").tobytes())
        fh.write(f"\n{kind} {n_cells} {len(cells)}\n".encode("ascii"))
        fh.write(cells.astype(">i4").tobytes())
        fh.write(b"\n")
    return Path(path)


def read_vtk_polydata(path: str | Path) -> dict:
    """Read a binary legacy VTK polydata file as written here.

    Returns ``{"title": str, "points": (N, 3) float64, "cells": {"VERTICES"|"LINES": [ids ...]}}``
    (each cell an int array of point ids).
    """
    if not Path(path).is_file():
        raise CtendoError("file not found", path)
    data = Path(path).read_bytes()
    pos = 0

    def line() -> str:
        nonlocal pos
        end = data.index(b"\n", pos)
        text = data[pos:end].decode("latin1").strip()
        pos = end + 1
        return text

    try:
        if not line().startswith("# vtk DataFile Version"):
            raise ValueError("no '# vtk DataFile' line")
        title = line()
        if line() != "BINARY" or line() != "DATASET POLYDATA":
            raise ValueError("not BINARY POLYDATA")
        word, n, dtype = line().split()
        if word != "POINTS" or dtype not in ("double", "float"):
            raise ValueError(f"unexpected {word} {dtype}")
        dt = np.dtype(">f8" if dtype == "double" else ">f4")
        n = int(n)
        pts = np.frombuffer(data, dt, 3 * n, pos).reshape(n, 3).astype(np.float64)
        pos += 3 * n * dt.itemsize
        cells: dict[str, list[np.ndarray]] = {}
        while pos < len(data):
            head = line()
            if not head:
                continue
            kind, n_cells, size = head.split()
            flat = np.frombuffer(data, ">i4", int(size), pos).astype(np.int64)
            pos += 4 * int(size)
            out, i = [], 0
            for _ in range(int(n_cells)):
                out.append(flat[i + 1: i + 1 + flat[i]])
                i += 1 + flat[i]
            if i != len(flat):
                raise ValueError(f"{kind}: sizes do not add up")
            cells[kind] = out
    except (ValueError, IndexError) as exc:
        raise CtendoError(f"not a legacy VTK polydata file written by ctendo ({exc})",
                          path) from None
    return {"title": title, "points": pts, "cells": cells}
