"""Fixtures for control tests: a synthetic corridor written as the real input files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.control.corridor import corridor_path, corridor_sdf, default_ct_from_phantom


@dataclass
class Case:
    path: Path
    cavity: Path
    frames: Path
    calibration: Path
    image_map: Path
    waypoints_plane: np.ndarray
    ct_from_phantom: np.ndarray
    base_from_phantom_est: np.ndarray
    sdf: object


def exact_image_map(setup):
    """plane_from_image of the true bench (the C-arm is tilted: a true homography)."""
    from ctendo_cli.calibration.image_map import ImageMap, dlt_homography

    g = np.linspace(-40, 80, 7)
    xy = np.array([(x, y) for x in g for y in g])
    uv = setup.image_from_phantom_points(np.column_stack([xy, np.zeros(len(xy))]))
    return ImageMap(dlt_homography(uv, xy))


def write_case(tmp: Path, *, registration_error: bool = True, short: bool = True) -> Case:
    from ctendo_cli.io.artifacts import CALIBRATION, CAVITY, FRAMES, IMAGE_MAP, write_json, \
        write_npz
    from ctendo_cli.kinematics.system import Compensation
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.planning.path_io import PlannedPath, save_path

    setup = default_setup()
    ctp = default_ct_from_phantom()
    wp = corridor_path(straight_mm=12.0 if short else 40.0, bend_mm=8.0 if short else 15.0,
                       bend_deg=25.0)
    sdf = corridor_sdf(wp, ctp, spacing_mm=0.5)
    lps = frames.apply(ctp, np.column_stack([wp, np.zeros(len(wp))]))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    planned = PlannedPath(
        waypoints_lps=lps, waypoints_plane=wp, ct_from_plane=ctp,
        landmarks_lps={"nostril": lps[0], "ostium": lps[len(lps) // 2], "target": lps[-1]},
        arc_length_mm=arc, clearance_mm=sdf.distance(lps), required_clearance_mm=2.0,
        d_o_mm=0.5, scope_radius_mm=1.5, length_mm=float(arc[-1]),
        min_clearance_mm=float(sdf.distance(lps).min()), planner="synthetic", seed=0,
        curvature_per_mm=np.zeros(len(wp)), time_s=0.0)
    p_path = save_path(tmp / "path.json", planned)
    cav = tmp / "cavity.npz"
    write_npz(cav, CAVITY, {"mask": (sdf.values > 0).astype(np.uint8), "sdf_mm": sdf.values,
                            "ijk_to_lps": sdf.ijk_to_lps})
    bfp = setup.base_from_phantom
    if registration_error:
        bfp = bfp @ frames.trans(0.25, -0.15, 0.2) @ frames.rot_z(0.002)
    fr = tmp / "frames.json"
    write_json(fr, FRAMES, {"transforms": [{"from": "phantom", "to": "base",
                                            "matrix": bfp.tolist()}]})
    cal = tmp / "calibration.json"
    c = Compensation.paper()
    write_json(cal, CALIBRATION, {"theta_rz": c.theta_rz, "k_c": c.k_c.tolist(),
                                  "std_error": [0.0] * 5, "condition_number": 1.0,
                                  "rmse_tip_after_mm": 0.0, "n_poses": 0})
    im = tmp / "image_map.json"
    write_json(im, IMAGE_MAP, {"plane_from_image": exact_image_map(setup).plane_from_image.tolist()})
    return Case(p_path, cav, fr, cal, im, wp, ctp, bfp, sdf)


@pytest.fixture(scope="session")
def case(tmp_path_factory) -> Case:
    return write_case(tmp_path_factory.mktemp("control-case"))
