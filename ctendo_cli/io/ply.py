"""PLY point clouds, meshes and line sets through open3d, in CT-LPS mm.

Slicer reads a PLY as LPS unless its header says ``comment SPACE=RAS``; open3d writes no
such comment, so our files load in Slicer in the right place. open3d's writers return
``False`` instead of raising (missing folder, empty geometry): every call is checked here.
Writes are atomic (temporary file, then rename).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import atomic_path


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
    return Path(path)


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
