"""The planned path artifact ``path.json`` (schema ``ctendo.path/1``): one reader, one writer.

Coordinates: ``waypoints_lps`` in CT-LPS mm; ``waypoints_plane`` are (x, y) mm in the frame
of the plane gamma_p, ``ct_from_plane`` (4, 4), whose origin is the nostril landmark, x axis
toward the ostium and z axis the plane normal (``frames.plane_frame(nostril, ostium,
target)``), so ``waypoints_lps == apply(ct_from_plane, [x, y, 0])``. The phantom frame {O_P}
of the paper is this plane frame (``ct_from_phantom = ct_from_plane``).

Per-waypoint arrays (N,): ``arc_length_mm`` from the nostril, ``clearance_mm`` (signed
distance to the cavity wall at the waypoint, from the 3-D distance field) and
``curvature_per_mm`` (1/mm, finite differences on the resampled path).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import PATH, Manifest, finite_array, read_json, write_json

LANDMARK_NAMES = ("nostril", "ostium", "target")


@dataclass
class PlannedPath:
    """A path from the nostril through the ostium to the target, on the plane gamma_p.

    Attributes
    ----------
    waypoints_lps : (N, 3) CT-LPS mm, nostril first, target last.
    waypoints_plane : (N, 2) mm, (x, y) in the plane frame (z = 0).
    ct_from_plane : (4, 4) rigid, plane frame -> CT-LPS.
    landmarks_lps : {"nostril", "ostium", "target"} -> (3,) CT-LPS mm.
    arc_length_mm : (N,) cumulative arc length along the waypoints, 0 at the nostril.
    clearance_mm : (N,) 3-D signed distance to the wall at each waypoint.
    required_clearance_mm : d_o + scope radius, the clearance every point of the path keeps.
    d_o_mm, scope_radius_mm : the two parts of ``required_clearance_mm``.
    length_mm : total arc length (== arc_length_mm[-1]).
    min_clearance_mm : smallest clearance along the path (waypoints and the segments between).
    planner : OMPL planner name used ("rrt", "rrtconnect", ...).
    seed : planner seed.
    curvature_per_mm : (N,) curvature of the resampled path, 1/mm.
    time_s : wall time of planning and post-processing.
    max_curvature_per_mm : what the flexible section can bend (NaN if unknown).
    curvature_exceeded : (N,) bool, curvature above ``max_curvature_per_mm``.
    ostium_index : index of the waypoint nearest the ostium landmark.
    details : free-form diagnostics (per-segment times, raw lengths, termination, config).
    """

    waypoints_lps: np.ndarray
    waypoints_plane: np.ndarray
    ct_from_plane: np.ndarray
    landmarks_lps: dict[str, np.ndarray]
    arc_length_mm: np.ndarray
    clearance_mm: np.ndarray
    required_clearance_mm: float
    d_o_mm: float
    scope_radius_mm: float
    length_mm: float
    min_clearance_mm: float
    planner: str
    seed: int
    curvature_per_mm: np.ndarray
    time_s: float
    max_curvature_per_mm: float = float("nan")
    curvature_exceeded: np.ndarray | None = None
    ostium_index: int = -1
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.waypoints_lps)

    @property
    def target_lps(self) -> np.ndarray:
        return self.landmarks_lps["target"]

    def to_payload(self) -> dict[str, Any]:
        """The JSON payload (without schema/manifest) as written by :func:`save_path`."""
        exceeded = (self.curvature_exceeded if self.curvature_exceeded is not None
                    else np.zeros(self.n, dtype=bool))
        return {
            "frame": "ct (LPS)", "units": "mm",
            "plane_frame": "origin nostril, x toward ostium, z = normal of gamma_p",
            "waypoints_lps": np.asarray(self.waypoints_lps, float),
            "waypoints_plane": np.asarray(self.waypoints_plane, float),
            "ct_from_plane": np.asarray(self.ct_from_plane, float),
            "landmarks_lps": {k: np.asarray(v, float) for k, v in self.landmarks_lps.items()},
            "arc_length_mm": np.asarray(self.arc_length_mm, float),
            "clearance_mm": np.asarray(self.clearance_mm, float),
            "required_clearance_mm": float(self.required_clearance_mm),
            "d_o_mm": float(self.d_o_mm),
            "scope_radius_mm": float(self.scope_radius_mm),
            "length_mm": float(self.length_mm),
            "min_clearance_mm": float(self.min_clearance_mm),
            "planner": str(self.planner),
            "seed": int(self.seed),
            "curvature_per_mm": np.asarray(self.curvature_per_mm, float),
            "max_curvature_per_mm": (None if not np.isfinite(self.max_curvature_per_mm)
                                     else float(self.max_curvature_per_mm)),
            "curvature_exceeded": np.asarray(exceeded, bool),
            "ostium_index": int(self.ostium_index),
            "time_s": float(self.time_s),
            "details": self.details,
        }


def save_path(path: str | Path, planned: PlannedPath, *, manifest: Manifest | None = None) -> Path:
    """Write ``planned`` as a ``ctendo.path/1`` JSON file, atomically."""
    return write_json(path, PATH, planned.to_payload(), manifest=manifest)


def _scalar(path: Path, doc: dict, key: str, default: float | None = None) -> float:
    v = doc.get(key, default)
    if v is None:
        return float("nan")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise CtendoError(f"{key}: not a number", path) from None
    return x


def load_path(path: str | Path) -> PlannedPath:
    """Read and check a ``path.json``; raises :class:`CtendoError` naming the file and field.

    Checks: shapes agree ((N, 3) LPS, (N, 2) plane, (N,) per-waypoint arrays), all finite,
    ``ct_from_plane`` rigid, and the LPS waypoints equal the plane waypoints mapped by
    ``ct_from_plane`` (to 1e-3 mm).
    """
    path = Path(path)
    doc = read_json(path, PATH)
    lps = finite_array(path, "waypoints_lps", doc["waypoints_lps"], shape=(None, 3))
    n = len(lps)
    if n < 2:
        raise CtendoError("waypoints_lps: a path needs at least 2 waypoints", path)
    plane = finite_array(path, "waypoints_plane", doc["waypoints_plane"], shape=(n, 2))
    ct_from_plane = finite_array(path, "ct_from_plane", doc["ct_from_plane"], shape=(4, 4))
    if not frames.is_rigid(ct_from_plane, tol=1e-6):
        raise CtendoError("ct_from_plane: not a rigid transform", path)
    back = frames.apply(ct_from_plane, np.column_stack([plane, np.zeros(n)]))
    if np.max(np.abs(back - lps)) > 1e-3:
        raise CtendoError("waypoints_lps and waypoints_plane disagree under ct_from_plane", path)
    raw_lm = doc.get("landmarks_lps", {})
    if not isinstance(raw_lm, dict):
        raise CtendoError("landmarks_lps: expected an object {nostril, ostium, target}", path)
    landmarks = {}
    for name in LANDMARK_NAMES:
        if name not in raw_lm:
            raise CtendoError(f"landmarks_lps: no {name!r}", path)
        landmarks[name] = finite_array(path, f"landmarks_lps.{name}", raw_lm[name], shape=(3,))

    def per_point(key: str, default: np.ndarray | None = None) -> np.ndarray:
        if key not in doc:
            if default is None:
                raise CtendoError(f"no {key!r}", path)
            return default
        return finite_array(path, key, doc[key], shape=(n,))

    seg = np.linalg.norm(np.diff(lps, axis=0), axis=1)
    arc = per_point("arc_length_mm", np.concatenate([[0.0], np.cumsum(seg)]))
    clearance = per_point("clearance_mm", np.full(n, np.nan))
    curvature = per_point("curvature_per_mm", np.zeros(n))
    exceeded = np.asarray(doc.get("curvature_exceeded", np.zeros(n, bool)), dtype=bool)
    if exceeded.shape != (n,):
        raise CtendoError(f"curvature_exceeded: expected shape {n}", path)
    d_o = _scalar(path, doc, "d_o_mm")
    radius = _scalar(path, doc, "scope_radius_mm")
    required = _scalar(path, doc, "required_clearance_mm", d_o + radius)
    return PlannedPath(
        waypoints_lps=lps, waypoints_plane=plane, ct_from_plane=ct_from_plane,
        landmarks_lps=landmarks, arc_length_mm=arc, clearance_mm=clearance,
        required_clearance_mm=required, d_o_mm=d_o, scope_radius_mm=radius,
        length_mm=_scalar(path, doc, "length_mm", float(arc[-1])),
        min_clearance_mm=_scalar(path, doc, "min_clearance_mm", float(np.nanmin(clearance))
                                 if np.isfinite(clearance).any() else None),
        planner=str(doc.get("planner", "unknown")), seed=int(doc.get("seed", 0)),
        curvature_per_mm=curvature, time_s=_scalar(path, doc, "time_s", 0.0),
        max_curvature_per_mm=_scalar(path, doc, "max_curvature_per_mm", None),
        curvature_exceeded=exceeded, ostium_index=int(doc.get("ostium_index", -1)),
        details=dict(doc.get("details", {})),
    )
