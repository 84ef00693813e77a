"""Surfaces of a cavity mask: wall points (obstacle cloud) and a marching-cubes mesh, CT-LPS mm."""

from __future__ import annotations

import numpy as np

from ctendo_cli import frames


def wall_points(mask: np.ndarray, ijk_to_lps: np.ndarray, *, max_points: int = 300_000) -> np.ndarray:
    """Points (N, 3) CT-LPS mm on the cavity wall.

    One point per voxel face between a cavity voxel and a non-cavity neighbour, at the face
    centre (where the signed distance field is zero under its half-voxel convention). Faces
    on the grid border count as wall. More than ``max_points`` are thinned with a fixed
    stride (deterministic).
    """
    m = np.pad(np.asarray(mask, dtype=bool), 1)
    pts = []
    for ax in range(3):
        a = np.take(m, np.arange(m.shape[ax] - 1), axis=ax)
        b = np.take(m, np.arange(1, m.shape[ax]), axis=ax)
        face = a ^ b
        kji = np.argwhere(face).astype(np.float64)
        kji[:, ax] += 0.5
        pts.append(kji - 1.0)  # undo the padding
    kji = np.concatenate(pts)
    if len(kji) > max_points:
        kji = kji[:: int(np.ceil(len(kji) / max_points))]
    return frames.apply(ijk_to_lps, kji[:, ::-1])


def cavity_mesh(mask: np.ndarray, ijk_to_lps: np.ndarray, *, max_voxels: int = 6_000_000
                ) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes surface of the mask: vertices (V, 3) CT-LPS mm, faces (F, 3).

    The mask is padded by one voxel so the surface closes at the grid border; volumes with
    more than ``max_voxels`` use a coarser marching step.
    """
    from skimage.measure import marching_cubes

    m = np.pad(np.asarray(mask, dtype=np.float32), 1)
    step = 1 if m.size <= max_voxels else int(np.ceil((m.size / max_voxels) ** (1 / 3)))
    verts, faces, _, _ = marching_cubes(m, level=0.5, step_size=step, allow_degenerate=False)
    kji = verts.astype(np.float64) - 1.0
    return frames.apply(ijk_to_lps, kji[:, ::-1]), faces.astype(np.int64)
