"""Reading what the evaluation consumes: runs (run.npz + run.json), the planned path.

Every reader validates shapes and finiteness and raises :class:`CtendoError` naming the file,
so the metrics can assume well-formed arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.system import N_JOINTS
from ctendo_cli.io.artifacts import RUN, RUN_SUMMARY, finite_array, read_json, read_npz, sha256_file
from ctendo_cli.planning.path_io import load_path as load_planned


@dataclass
class Run:
    """One closed-loop trial as recorded by ``ctendo run-control`` (frame: robot base, mm, s).

    Attributes
    ----------
    name : str
        Trial label (the run's folder name, e.g. ``run-3``).
    source : Path
        The run.npz file.
    t_s : (T,)
    q, q_dot : (T, 11)
        Joint angles (rad) and velocities (rad/s), arm 1..7 then endoscope 1..4.
    tip_true_base : (T, 3)
        Where the tip really was.
    tip_measured_base : (T, 3)
        The tip the controller saw (NaN where no measurement arrived).
    target_base : (T, 3)
        The waypoint the controller steered to.
    min_clearance_mm : (T,)
        Smallest distance of the scope body to the cavity wall.
    solve_time_s : (T,)
        QP solve time per control tick (NaN where no QP was solved).
    status : (T,) int
        Status code per tick; ``status_names`` maps codes to names.
    waypoint_index : (T,) int or None
    image_time_s : (T,) or None
        Image processing time per frame, NaN where no image was taken.
    path_base : (N, 3) or None
        The path the run followed, in the base frame.
    base_from_phantom_true, base_from_phantom_est : (4, 4)
        True bench pose of the phantom and the registration's estimate of it.
    summary : dict
        run.json (RUN_SUMMARY), or an empty dict when there is none.
    """

    name: str
    source: Path
    t_s: np.ndarray
    q: np.ndarray
    q_dot: np.ndarray
    tip_true_base: np.ndarray
    tip_measured_base: np.ndarray
    target_base: np.ndarray
    min_clearance_mm: np.ndarray
    solve_time_s: np.ndarray
    status: np.ndarray
    waypoint_index: np.ndarray | None
    image_time_s: np.ndarray | None
    path_base: np.ndarray | None
    base_from_phantom_true: np.ndarray
    base_from_phantom_est: np.ndarray | None
    summary: dict[str, Any] = field(default_factory=dict)
    status_names: dict[int, str] = field(default_factory=dict)
    summary_source: Path | None = None
    tip_source: str = "true"

    @property
    def n_samples(self) -> int:
        return int(len(self.t_s))

    @property
    def tip_base(self) -> np.ndarray:
        """(T, 3) the tip the evaluation scores: the true tip, or the measured one when the
        run has no ground truth (a hardware run); NaN rows where none."""
        return self.tip_true_base if self.tip_source == "true" else self.tip_measured_base

    @property
    def trace_mask(self) -> np.ndarray:
        """(T,) bool: ticks with a tip position in :attr:`tip_base`."""
        return np.all(np.isfinite(self.tip_base), axis=1)


@dataclass(frozen=True)
class PathForEvaluation:
    """The planned path of path.json, in the frames the evaluation needs.

    Attributes
    ----------
    source : Path
    sha256 : str
    waypoints_phantom : (N, 3)
        The path in the phantom frame {O_P} (= the plane frame of gamma_p: z = 0 on it), mm.
    ct_from_plane : (4, 4)
    d_o_mm : float or None
        The controller's distance tolerance to obstacles (the paper's d_o), if path.json has it.
    required_clearance_mm : float or None
    """

    source: Path
    sha256: str
    waypoints_phantom: np.ndarray
    ct_from_plane: np.ndarray
    d_o_mm: float | None
    required_clearance_mm: float | None

    def in_base(self, base_from_phantom: np.ndarray) -> np.ndarray:
        """The path (N, 3) in the robot base frame under a given phantom pose."""
        return frames.apply(base_from_phantom, self.waypoints_phantom)


def load_path(path: str | Path) -> PathForEvaluation:
    """Read path.json (PATH, via :func:`ctendo_cli.planning.path_io.load_path`) for evaluation."""
    path = Path(path)
    planned = load_planned(path)
    n = planned.n

    def opt(v: float) -> float | None:
        return float(v) if np.isfinite(v) else None

    return PathForEvaluation(
        source=path, sha256=sha256_file(path),
        waypoints_phantom=np.column_stack([planned.waypoints_plane, np.zeros(n)]),
        ct_from_plane=np.asarray(planned.ct_from_plane, float), d_o_mm=opt(planned.d_o_mm),
        required_clearance_mm=opt(planned.required_clearance_mm))


def parse_status_names(value: Any) -> dict[int, str]:
    """Status code -> name from run.json's table: a list (index = code) or a dict either way."""
    if isinstance(value, list):
        return {i: str(n) for i, n in enumerate(value)}
    if isinstance(value, dict):
        out: dict[int, str] = {}
        for k, v in value.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                out[int(v)] = str(k)  # {"hold": 0, ...}
            else:
                try:
                    out[int(k)] = str(v)  # {"0": "hold", ...}
                except ValueError:
                    continue
        return out
    return {}


def _trial_name(source: Path) -> str:
    return source.parent.name if source.stem == "run" and source.parent.name else source.stem


def load_run(path: str | Path, *, summary_path: str | Path | None = None) -> Run:
    """Read run.npz (RUN) and the run.json beside it (RUN_SUMMARY, optional).

    Raises
    ------
    CtendoError
        Unreadable files, missing arrays, inconsistent lengths, non-finite true tips, or an
        empty run (no samples).
    """
    path = Path(path)
    art = read_npz(path, RUN)
    a = art.arrays
    t = finite_array(path, "t_s", a["t_s"], shape=(None,))
    n = len(t)
    if n == 0:
        raise CtendoError("the run is empty (no samples): did run-control stop before its "
                          "first tick?", path)

    def arr(key: str, shape: tuple, *, finite: bool = True) -> np.ndarray:
        if key not in a:
            raise CtendoError(f"{RUN.id} file lacks array {key!r}", path)
        if finite:
            return finite_array(path, key, a[key], shape=shape)
        v = np.asarray(a[key], dtype=float)
        if v.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, v.shape)):
            want = "x".join("N" if s is None else str(s) for s in shape)
            raise CtendoError(f"{key}: expected shape {want}, got {'x'.join(map(str, v.shape))}",
                              path)
        return v

    def opt(key: str, shape: tuple, *, finite: bool = True) -> np.ndarray | None:
        return arr(key, shape, finite=finite) if key in a else None

    run = Run(
        name=_trial_name(path), source=path, t_s=t,
        q=arr("q", (n, N_JOINTS)), q_dot=arr("q_dot", (n, N_JOINTS)),
        tip_true_base=arr("tip_true_base", (n, 3), finite=False),
        tip_measured_base=arr("tip_measured_base", (n, 3), finite=False),
        target_base=arr("target_base", (n, 3), finite=False),
        min_clearance_mm=arr("min_clearance_mm", (n,), finite=False),
        solve_time_s=arr("solve_time_s", (n,), finite=False),
        status=np.asarray(a["status"]).astype(int).reshape(-1),
        waypoint_index=(np.asarray(a["waypoint_index"]).astype(int).reshape(-1)
                        if "waypoint_index" in a else None),
        image_time_s=opt("image_time_s", (n,), finite=False),
        path_base=opt("path_base", (None, 3)),
        base_from_phantom_true=arr("base_from_phantom_true", (4, 4)),
        base_from_phantom_est=opt("base_from_phantom_est", (4, 4)),
    )
    if np.all(np.isfinite(run.tip_true_base)):
        run.tip_source = "true"
    elif np.isfinite(run.tip_true_base).all(axis=1).sum() >= 2:
        run.tip_source = "true"  # a plant that lost its ground truth for some ticks
    elif np.isfinite(run.tip_measured_base).all(axis=1).sum() >= 2:
        run.tip_source = "measured"  # no ground truth (hardware): score the image measurements
    else:
        raise CtendoError("tip_true_base has no finite rows and tip_measured_base fewer than 2: "
                          "no tip trace to evaluate", path)
    if len(run.status) != n:
        raise CtendoError(f"status: expected {n} entries, got {len(run.status)}", path)
    if run.waypoint_index is not None and len(run.waypoint_index) != n:
        raise CtendoError(f"waypoint_index: expected {n} entries, got {len(run.waypoint_index)}",
                          path)
    if np.any(np.diff(t) < 0):
        raise CtendoError("t_s is not increasing", path)
    if not frames.is_rigid(run.base_from_phantom_true, tol=1e-5):
        raise CtendoError("base_from_phantom_true is not a rigid transform", path)

    sp = Path(summary_path) if summary_path is not None else path.with_name("run.json")
    if sp.is_file():
        run.summary = read_json(sp, RUN_SUMMARY)
        run.summary_source = sp
        for key in ("status_names", "status_codes"):
            if key in run.summary:
                run.status_names = parse_status_names(run.summary[key])
                break
    elif summary_path is not None:
        raise CtendoError("run summary not found", sp)
    return run


def with_unique_names(runs: list[Run]) -> list[Run]:
    """Give runs with the same name (two ``run`` folders) distinct labels: ``run (2)``."""
    seen: dict[str, int] = {}
    for r in runs:
        seen[r.name] = seen.get(r.name, 0) + 1
    if all(v == 1 for v in seen.values()):
        return runs
    count: dict[str, int] = {}
    for r in runs:
        if seen[r.name] > 1:
            count[r.name] = count.get(r.name, 0) + 1
            r.name = f"{r.name} ({count[r.name]})"
    return runs
