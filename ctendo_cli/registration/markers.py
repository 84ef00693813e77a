"""``markers.json`` (schema ``ctendo.markers/1``): marker bodies measured by the stereo camera.

Format (mm everywhere; a user can fill it by hand)::

    {
      "schema": "ctendo.markers/1",
      "units": "mm",                        # optional; anything but "mm" is refused
      "camera_frame": "camera",             # name of the tracker frame (default "camera")
      "q_measured": [q1, ..., q11],         # rad: arm joints 1..7, endoscope joints 1..4,
                                            # read from the robot while the markers were measured
      "base_from_endo": [[4x4]],            # optional: the endoscope marker frame in the robot
                                            # base, if known otherwise (default: kinematics at q)
      "bodies": {
        "phantom": {                        # body name (free text)
          "frame": "phantom",               # its frame (default: the body name); see below
          "markers": [
            {"id": "P1",                    # unique within the body
             "body_mm": [x, y, z],          # known position in the body's own frame
             "measured_mm": [[x, y, z], ...],  # camera-frame measurements, one per frame
                                               # (or a single [x, y, z]); averaged
             "weight": 1.0},                # optional registration weight
            ...
          ],
          "measured": {"P1": [[x, y, z], ...]}  # optional alternative to "measured_mm": a
                                                # tracker export keyed by marker id
        },
        "carm": {...}, "endo": {...},
        "base": {...}                       # optional cross-check: markers with known
                                            # coordinates in the robot base (frame "base"),
                                            # or frame "flange" (known on the robot flange)
      },
      "targets_phantom_mm": {"target": [x, y, z]},  # optional: TRE points, phantom frame
                                            # (register --path overrides them)
      "truth": {"transforms": [...]}        # optional (simulations): true transforms, only
                                            # used to report the estimate's error
    }

Frames needed: one body each of frame ``phantom`` ({O_P}: x, y on gamma_p), ``carm`` ({O_A}:
origin isocentre, x/y along the image u/v axes, z toward the source) and ``endo`` ({O_E}: the
endoscope base's marker frame, as the kinematics model defines it). Every body needs at least
3 measured, non-collinear markers (4 or more give FRE and outlier rejection; 5 or more make a
single displaced marker unambiguous). A marker with no measurement (occluded) is skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import finite_array
from ctendo_cli.registration.rigid import check_marker_geometry

REQUIRED_FRAMES = ("phantom", "carm", "endo")
CROSS_CHECK_FRAMES = ("base", "flange")
N_JOINTS = 11


@dataclass(frozen=True)
class MarkerBody:
    """One rigid body's markers: model coordinates and averaged camera measurements.

    Attributes
    ----------
    name, frame : str
    ids : list[str]
        Measured markers, in file order (unmeasured ones are in ``unseen``).
    body_mm : (N, 3)
        Model coordinates in the body frame.
    measured_mm : (N, 3)
        Mean of the measurements, camera frame.
    n_frames : (N,) int
        Number of measurements averaged per marker.
    spread_mm : (N,)
        RMS 3-D deviation of the single measurements from their mean (0 for one frame).
    weights : (N,)
    unseen : list[str]
    frame_deviations : list[(F_i, 3)]
        Single measurements minus their mean, for the FLE-from-jitter estimate.
    """

    name: str
    frame: str
    ids: list[str]
    body_mm: np.ndarray
    measured_mm: np.ndarray
    n_frames: np.ndarray
    spread_mm: np.ndarray
    weights: np.ndarray
    unseen: list[str]
    frame_deviations: list[np.ndarray]


@dataclass(frozen=True)
class MarkerSet:
    """A parsed, validated ``markers.json``."""

    bodies: dict[str, MarkerBody]  # by frame name
    camera_frame: str
    q_measured: np.ndarray  # (11,) rad
    base_from_endo: np.ndarray | None  # (4, 4) if given in the file
    truth: dict[str, Any] | None
    targets_phantom: dict[str, np.ndarray]  # {name: (3,)} mm, phantom frame; may be empty

    def body(self, frame: str) -> MarkerBody:
        return self.bodies[frame]


def _looks_like_metres(pts: np.ndarray) -> bool:
    """Extent < 1 and all |coordinates| < 10: a rigid body measured in metres, not mm.

    (A marker body under 1 mm across is no usable body in mm; a camera up to 10 m away
    keeps metre coordinates below 10.)
    """
    return bool(np.all(np.abs(pts) < 10.0) and np.linalg.norm(np.ptp(pts, axis=0)) < 1.0)


def _frames_array(path: Path, where: str, value: Any) -> np.ndarray:
    arr = np.asarray(finite_array(path, where, value), dtype=float)
    if arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise CtendoError(f"{where}: expected [x, y, z] or a list of [x, y, z] (mm)", path)
    return arr


def _parse_body(path: Path, name: str, spec: Any, *, collinear_tol_mm: float) -> MarkerBody:
    where = f"bodies.{name}"
    if not isinstance(spec, dict):
        raise CtendoError(f"{where}: expected an object with 'markers'", path)
    unknown = set(spec) - {"frame", "markers", "measured", "description"}
    if unknown:
        raise CtendoError(f"{where}: unknown keys {sorted(unknown)}", path)
    frame = str(spec.get("frame", name))
    markers = spec.get("markers")
    if not isinstance(markers, list):
        raise CtendoError(f"{where}.markers: expected a list of markers", path)
    measured_map = spec.get("measured", {})
    if not isinstance(measured_map, dict):
        raise CtendoError(f"{where}.measured: expected an object {{id: [[x, y, z], ...]}}", path)
    ids: list[str] = []
    for k, m in enumerate(markers):
        if not isinstance(m, dict) or "id" not in m or "body_mm" not in m:
            raise CtendoError(f"{where}.markers[{k}]: needs 'id' and 'body_mm'", path)
        unknown = set(m) - {"id", "body_mm", "measured_mm", "weight"}
        if unknown:
            raise CtendoError(f"{where}.markers[{k}]: unknown keys {sorted(unknown)}", path)
        ids.append(str(m["id"]))
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise CtendoError(f"{where}: duplicate marker ids {dup}", path)
    stray = sorted(set(map(str, measured_map)) - set(ids))
    if stray:
        raise CtendoError(f"{where}: marker ids do not match: measured has {stray}, which the "
                          f"body's markers ({ids}) do not", path)
    seen_ids, body, meas, nf, spread, wts, devs, unseen = [], [], [], [], [], [], [], []
    for k, (m, mid) in enumerate(zip(markers, ids)):
        p = finite_array(path, f"{where}.markers[{k}].body_mm", m["body_mm"], shape=(3,))
        in_map = mid in {str(x) for x in measured_map}
        if "measured_mm" in m and in_map:
            raise CtendoError(f"{where}: marker {mid} is measured twice ('measured_mm' and "
                              "'measured')", path)
        raw = m.get("measured_mm") if "measured_mm" in m else (
            {str(x): v for x, v in measured_map.items()}.get(mid))
        if raw is None or (isinstance(raw, list) and len(raw) == 0):
            unseen.append(mid)
            continue
        fr = _frames_array(path, f"{where}.markers[{k}] ({mid}) measurements", raw)
        w = float(m.get("weight", 1.0))
        if not np.isfinite(w) or w <= 0:
            raise CtendoError(f"{where}.markers[{k}] ({mid}): weight must be > 0", path)
        mean = fr.mean(axis=0)
        seen_ids.append(mid)
        body.append(p)
        meas.append(mean)
        nf.append(len(fr))
        devs.append(fr - mean)
        spread.append(float(np.sqrt(np.mean(np.sum((fr - mean) ** 2, axis=1)))))
        wts.append(w)
    body_arr = np.array(body, dtype=float).reshape(-1, 3)
    meas_arr = np.array(meas, dtype=float).reshape(-1, 3)
    if len(seen_ids) < 3:
        raise CtendoError(f"{where}: needs at least 3 measured markers, has {len(seen_ids)}"
                          + (f" (unmeasured: {unseen})" if unseen else ""), path)
    for what, pts in (("body_mm", body_arr), ("measured positions", meas_arr)):
        if _looks_like_metres(pts):
            raise CtendoError(f"{where}: {what} coordinates look like metres (the markers "
                              "span less than 1 unit); ctendo expects mm", path)
    why = check_marker_geometry(body_arr, collinear_tol_mm=collinear_tol_mm)
    if why:
        raise CtendoError(f"{where}: {why}", path)
    return MarkerBody(name, frame, seen_ids, body_arr, meas_arr, np.array(nf), np.array(spread),
                      np.array(wts), unseen, devs)


def parse_markers(doc: dict[str, Any], path: str | Path, *,
                  collinear_tol_mm: float = 1.0) -> MarkerSet:
    """Validate a ``markers.json`` document (already schema-checked) into a :class:`MarkerSet`.

    Raises :class:`CtendoError` naming ``path`` for: fewer than 3 measured markers in a body,
    collinear markers, measurement ids that match no marker, duplicate ids, NaN/Inf,
    coordinates that look like metres, a missing phantom/carm/endo body, a bad ``q_measured``.
    """
    path = Path(path)
    units = doc.get("units", "mm")
    if units != "mm":
        raise CtendoError(f"units {units!r}: ctendo expects mm", path)
    bodies_spec = doc.get("bodies")
    if not isinstance(bodies_spec, dict) or not bodies_spec:
        raise CtendoError("'bodies' must be an object {name: {frame, markers}}", path)
    bodies: dict[str, MarkerBody] = {}
    for name, spec in bodies_spec.items():
        b = _parse_body(path, str(name), spec, collinear_tol_mm=collinear_tol_mm)
        if b.frame in bodies:
            raise CtendoError(f"bodies {bodies[b.frame].name!r} and {b.name!r} both have frame "
                              f"{b.frame!r}", path)
        bodies[b.frame] = b
    missing = [f for f in REQUIRED_FRAMES if f not in bodies]
    if missing:
        raise CtendoError(f"no body with frame {missing} (need {list(REQUIRED_FRAMES)}; found "
                          f"{sorted(bodies)})", path)
    camera = str(doc.get("camera_frame", "camera"))
    if camera in bodies:
        raise CtendoError(f"camera_frame {camera!r} is also a body's frame", path)
    if "q_measured" not in doc:
        raise CtendoError(f"q_measured missing: the {N_JOINTS} joint angles (rad, arm 1..7 then "
                          "endoscope 1..4) at measurement time", path)
    q = finite_array(path, "q_measured", doc["q_measured"], shape=(N_JOINTS,))
    bfe = doc.get("base_from_endo")
    if bfe is not None:
        bfe = finite_array(path, "base_from_endo", bfe, shape=(4, 4))
        if not frames.is_rigid(bfe, tol=1e-6):
            raise CtendoError("base_from_endo: not a rigid transform", path)
    truth = doc.get("truth")
    raw_targets = doc.get("targets_phantom_mm", {})
    if not isinstance(raw_targets, dict):
        raise CtendoError("targets_phantom_mm: expected {name: [x, y, z]}", path)
    targets = {str(k): finite_array(path, f"targets_phantom_mm.{k}", v, shape=(3,))
               for k, v in raw_targets.items()}
    return MarkerSet(bodies, camera, q, bfe, truth if isinstance(truth, dict) else None, targets)
