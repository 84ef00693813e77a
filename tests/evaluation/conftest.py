"""Tiny synthetic runs, written with the project's real writers, whose metrics are known.

The plan is a straight 30 mm path along the plane's x axis. A trial's true tip starts 3 mm
before the path (the approach from outside the nostril) and then runs parallel to it, offset
by a fixed vector (in the phantom frame), so every waypoint error and every path error equals
the offset's length, and the out-of-plane error its z component.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.io.artifacts import RUN, RUN_SUMMARY, write_json, write_npz
from ctendo_cli.planning.path_io import PlannedPath, save_path

DT_S = 0.1
STATUS_NAMES = ["hold", "ok", "reached"]
BASE_FROM_PHANTOM = frames.trans(560.0, 10.0, 260.0) @ frames.rot_z(0.3) @ frames.rot_x(0.1)
# The registration's estimate: 0.2 mm off the truth (the controller follows this one).
BASE_FROM_PHANTOM_EST = frames.trans(0.2, 0.0, 0.0) @ BASE_FROM_PHANTOM
CT_FROM_PLANE = frames.trans(-10.0, 40.0, 20.0) @ frames.rot_y(0.4) @ frames.rot_z(-0.2)
PATH_LENGTH_MM = 30.0


def path_plane_xy(n: int = 31) -> np.ndarray:
    return np.column_stack([np.linspace(0.0, PATH_LENGTH_MM, n), np.zeros(n)])


@pytest.fixture
def path_json(tmp_path: Path) -> Path:
    xy = path_plane_xy()
    lps = frames.apply(CT_FROM_PLANE, np.column_stack([xy, np.zeros(len(xy))]))
    arc = xy[:, 0].copy()
    planned = PlannedPath(
        waypoints_lps=lps, waypoints_plane=xy, ct_from_plane=CT_FROM_PLANE,
        landmarks_lps={"nostril": lps[0], "ostium": lps[15], "target": lps[-1]},
        arc_length_mm=arc, clearance_mm=np.full(len(xy), 3.0), required_clearance_mm=2.0,
        d_o_mm=0.5, scope_radius_mm=1.5, length_mm=PATH_LENGTH_MM, min_clearance_mm=3.0,
        planner="rrtconnect", seed=0, curvature_per_mm=np.zeros(len(xy)), time_s=0.1)
    return save_path(tmp_path / "plan" / "path.json", planned)


def _make_run(folder: Path, *, offset_phantom=(0.0, 0.36, 0.48), n_samples: int | None = None,
             moving: bool = True, path_shift_mm=(0.0, 0.0, 0.0),
             base_from_phantom: np.ndarray = BASE_FROM_PHANTOM, success: bool = True,
             all_hold: bool = False) -> Path:
    """Write folder/run.npz and folder/run.json; returns run.npz.

    The tip runs from x = -3 mm to x = 30 mm in 0.1 mm steps (331 ticks, 0.1 s apart).
    Clearance is 1.0 mm except ticks 100-104 at 0.3 mm (below d_o = 0.5) and tick 200 at
    -0.1 mm (contact). Every 10th tick has an image (processing time 0.02 s); the detector
    misses at ticks 50 and 60. QP solves take 1 ms, the last 5 ms. Joint 0 is over 1.0 rad at
    tick 40; joint 3's speed is over 2.0 rad/s at ticks 41 and 42.
    """
    x = np.round(np.arange(-3.0, PATH_LENGTH_MM + 1e-9, 0.1), 10)
    if n_samples is not None:
        x = x[:n_samples]
    n = len(x)
    tip_phantom = np.column_stack([x, np.zeros(n), np.zeros(n)]) + np.asarray(offset_phantom)
    if not moving:
        tip_phantom[:] = tip_phantom[0]
    tip_base = frames.apply(base_from_phantom, tip_phantom)
    t = np.arange(n) * DT_S
    clearance = np.full(n, 1.0)
    clearance[100:105] = 0.3
    if n > 200:
        clearance[200] = -0.1
    image_t = np.full(n, np.nan)
    image_t[::10] = 0.02
    measured = np.full((n, 3), np.nan)
    measured[::10] = tip_base[::10] + np.array([0.1, 0.0, 0.0])
    measured[[i for i in (50, 60) if i < n]] = np.nan
    solve = np.full(n, 1e-3)
    if n:
        solve[-1] = 5e-3
    status = np.ones(n, dtype=np.int8)
    status[:5] = 0
    status[-20:] = 2
    if all_hold:
        status[:] = 0
    q = np.zeros((n, 11))
    q_dot = np.zeros((n, 11))
    if n > 42:
        q[40, 0] = 1.2
        q_dot[41:43, 3] = 2.5
    xy = path_plane_xy()
    path_phantom = np.column_stack([xy, np.zeros(len(xy))]) + np.asarray(path_shift_mm)
    arrays = {
        "t_s": t, "q": q, "q_dot": q_dot, "tip_true_base": tip_base,
        "tip_measured_base": measured,
        "target_base": np.tile(frames.apply(BASE_FROM_PHANTOM_EST, path_phantom[-1:]), (n, 1)),
        "min_clearance_mm": clearance, "solve_time_s": solve, "status": status,
        "waypoint_index": np.minimum(np.maximum(0, np.floor(x)).astype(np.int32), 30),
        "image_time_s": image_t,
        "path_base": frames.apply(BASE_FROM_PHANTOM_EST, path_phantom),
        "base_from_phantom_true": base_from_phantom,
        "base_from_phantom_est": BASE_FROM_PHANTOM_EST,
    }
    folder.mkdir(parents=True, exist_ok=True)
    npz = write_npz(folder / "run.npz", RUN, arrays, meta={"frame": "base", "units": "mm"})
    write_json(folder / "run.json", RUN_SUMMARY, {
        "success": success, "time_to_target_s": float(t[-1]) if success and n else None,
        "faults": [], "status_names": STATUS_NAMES})
    return npz


@pytest.fixture
def two_runs(tmp_path: Path) -> list[Path]:
    """Trial 1 offset 0.6 mm (0.36 in-plane, 0.48 out of plane), trial 2 offset 0.8 mm in-plane."""
    return [_make_run(tmp_path / "run-1"),
            _make_run(tmp_path / "run-2", offset_phantom=(0.0, -0.8, 0.0))]


@pytest.fixture
def make_run():
    """The run writer, for tests that need a variant (see :func:`_make_run`)."""
    return _make_run


@pytest.fixture
def base_from_phantom() -> np.ndarray:
    return BASE_FROM_PHANTOM.copy()
