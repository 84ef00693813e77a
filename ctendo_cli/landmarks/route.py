"""The widest route through a cavity and the neck along it.

The route from the nostril to every voxel is the minimum of the integral of
``clearance^-power`` ds (``skimage.graph.MCP_Geometric`` on the signed distance field, voxels
below ``floor_mm`` closed): it keeps to the middle of passages and takes the widest way
where there are several, as a maximum-clearance path does, while staying a geodesic.
"""

from __future__ import annotations

import numpy as np

from ctendo_cli.errors import CtendoError


class RouteTree:
    """Widest routes from one start voxel (k, j, i) of ``sdf_mm`` (K, J, I) to ``goals``.

    Only the box of voxels open to the route is searched, and the search stops once every
    goal is reached (the frontier grows by cost, so the far ends of the cavity are left).
    """

    def __init__(self, sdf_mm: np.ndarray, spacing_kji_mm: np.ndarray, start_kji: tuple[int, int, int],
                 goals_kji: list[tuple[int, int, int]], *, floor_mm: float, power: float) -> None:
        from skimage.graph import MCP_Geometric

        self.sdf = np.asarray(sdf_mm, np.float64)
        open_ = self.sdf >= floor_mm
        if not open_[start_kji]:
            raise CtendoError(f"the route's start has {self.sdf[start_kji]:.2f} mm clearance, "
                              f"below its floor of {floor_mm:g} mm")
        nz = np.nonzero(open_)
        self._lo = np.array([a.min() for a in nz])
        hi = np.array([a.max() + 1 for a in nz])
        box = tuple(slice(int(a), int(b)) for a, b in zip(self._lo, hi))
        sub = self.sdf[box]
        cost = np.full(sub.shape, np.inf)
        cost[open_[box]] = sub[open_[box]] ** -power
        self._mcp = MCP_Geometric(cost, sampling=tuple(float(v) for v in spacing_kji_mm))
        ends = [self._local(g) for g in goals_kji if open_[g]]
        self.cumulative, _ = self._mcp.find_costs([self._local(start_kji)], ends or None,
                                                  find_all_ends=True)

    def _local(self, kji) -> tuple[int, int, int]:
        return tuple(int(v) for v in np.asarray(kji) - self._lo)  # type: ignore[return-value]

    def reachable(self, kji: tuple[int, int, int]) -> bool:
        local = np.asarray(self._local(kji))
        if np.any(local < 0) or np.any(local >= self.cumulative.shape):
            return False
        return bool(np.isfinite(self.cumulative[tuple(local)]))

    def route(self, goal_kji: tuple[int, int, int]) -> np.ndarray:
        """(N, 3) int voxel indices (k, j, i) from the start to ``goal_kji`` (reachable)."""
        return np.asarray(self._mcp.traceback(self._local(goal_kji)), dtype=np.int64) + self._lo


def arc_mm(route_kji: np.ndarray, spacing_kji_mm: np.ndarray) -> np.ndarray:
    """(N,) arc length along a voxel route, mm, from its first voxel."""
    steps = np.linalg.norm(np.diff(route_kji, axis=0) * spacing_kji_mm, axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def first_neck(profile_mm: np.ndarray, *, recovery_mm: float, flat_mm: float
               ) -> tuple[int, int, int] | None:
    """The first narrowing of a clearance profile walked from its index 0.

    Walking on, the running minimum is a neck once the clearance has risen ``recovery_mm``
    above it. Returns ``(i_min, i_lo, i_hi)``: the minimum and the stretch around it within
    ``flat_mm`` of it (a canal's length), or None when the profile never recovers (no neck).
    """
    i_min = 0
    for i in range(1, len(profile_mm)):
        if profile_mm[i] < profile_mm[i_min]:
            i_min = i
        elif profile_mm[i] >= profile_mm[i_min] + recovery_mm:
            lo = hi = i_min
            level = profile_mm[i_min] + flat_mm
            while lo > 0 and profile_mm[lo - 1] <= level:
                lo -= 1
            while hi < len(profile_mm) - 1 and profile_mm[hi + 1] <= level:
                hi += 1
            return i_min, lo, hi
    return None
