"""`ctendo evaluate` end to end on the synthetic runs: files, report content, error exits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.cli.main import run as ctendo
from ctendo_cli.io.artifacts import CAVITY, IMAGE_MAP, METRICS, read_json, write_json, write_npz

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _call(capsys, *args) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        ctendo([str(a) for a in args])
    out, err = capsys.readouterr()
    return exc.value.code, out, err


@pytest.fixture
def cavity_npz(tmp_path: Path, path_json: Path) -> Path:
    """A box of air around the path (in CT-LPS), 1 mm voxels."""
    from ctendo_cli.planning.path_io import load_path

    lps = load_path(path_json).waypoints_lps
    lo = lps.min(axis=0) - 12.0
    shape = tuple(int(x) for x in np.ceil(lps.max(axis=0) + 12.0 - lo)[::-1])  # (k, j, i)
    ijk_to_lps = frames.trans(*lo)
    mask = np.zeros(shape, np.uint8)
    mask[4:-4, 4:-4, 4:-4] = 1
    return write_npz(tmp_path / "cavity.npz", CAVITY, {
        "mask": mask, "sdf_mm": np.zeros(shape, np.float32), "ijk_to_lps": ijk_to_lps})


def test_evaluate_writes_report_metrics_and_figures(tmp_path, capsys, path_json, two_runs,
                                                    cavity_npz):
    out_dir = tmp_path / "report"
    code, out, err = _call(capsys, "evaluate", *two_runs, "--path", path_json, "--cavity",
                           cavity_npz, "--out-dir", out_dir)
    assert code == 0, err
    assert out.strip() == str(out_dir / "report.md")
    doc = read_json(out_dir / "metrics.json", METRICS)
    assert [t["name"] for t in doc["trials"]] == ["run-1", "run-2"]
    assert doc["summary"]["waypoint_rmse_mm"] == pytest.approx(np.sqrt(0.5))
    assert doc["mm_per_px"] == pytest.approx(0.42)
    assert "pixel_mm_at_iso" in doc["mm_per_px_source"]
    assert doc["clearance_threshold_mm"] == pytest.approx(0.5)
    # Joint limits of the default system: our synthetic 1.2 rad on joint 1 is inside them,
    # the 2.5 rad/s on joint 4 is over its 2.44 rad/s.
    assert doc["trials"][0]["joint_limit_violation_ticks"] == 0
    assert doc["trials"][0]["speed_limit_violation_ticks"] == 2
    figs = sorted(doc["figures"])
    assert figs == ["error_clearance.png", "fig10a_paths.png", "fig10b_waypoint_rmse.png"]
    import matplotlib.image as mpimg

    for f in figs:
        data = (out_dir / f).read_bytes()
        assert data[:8] == PNG_MAGIC
        h, w = mpimg.imread(out_dir / f).shape[:2]
        assert h > 200 and w > 400
    report = (out_dir / "report.md").read_text()
    for heading in ("## Against the paper", "## Table II", "## Path-following accuracy",
                    "Error at each selected waypoint", "## Success and time to target",
                    "## Safety", "## Controller: QP solve time", "## Kinematics verification",
                    "## Figures", "## Definitions"):
        assert heading in report
    for f in figs:
        assert f"]({f})" in report
    for paper in ("1.48 mm", "1.16 s", "100 %", "81 s", "1.11 / 0.32 mm"):
        assert paper in report
    assert "0.71 mm" in report  # our mean waypoint RMSE, sqrt(0.5)
    assert doc["manifest"]["outputs"]["report.md"]
    assert not [p for p in out_dir.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_image_map_sets_the_pixel_scale(tmp_path, capsys, path_json, two_runs):
    H = np.array([[0.5, 0.0, -60.0], [0.0, 0.5, -60.0], [0.0, 0.0, 1.0]])
    im = write_json(tmp_path / "image_map.json", IMAGE_MAP, {"plane_from_image": H})
    code, _, err = _call(capsys, "evaluate", two_runs[0], "--path", path_json, "--image-map", im,
                         "--n-waypoints", 4, "--out-dir", tmp_path / "r")
    assert code == 0, err
    doc = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert doc["mm_per_px"] == pytest.approx(0.5)
    assert "image map" in doc["mm_per_px_source"]
    assert doc["waypoints"]["n"] == 4
    assert doc["trials"][0]["waypoint_max_px"] == pytest.approx(0.6 / 0.5)


@pytest.mark.parametrize("case, message", [
    ("empty", "the run is empty"),
    ("still", "the run never started"),
    ("other_path", "followed a different path"),
    ("mismatched", "runs followed different paths"),
    ("wrong_kind", "wrong kind of file"),
])
def test_errors_exit_1_and_write_nothing(tmp_path, capsys, path_json, make_run, case, message):
    if case == "empty":
        runs = [make_run(tmp_path / "e", n_samples=0)]
    elif case == "still":
        runs = [make_run(tmp_path / "s", moving=False)]
    elif case == "other_path":
        runs = [make_run(tmp_path / "o", path_shift_mm=(3.0, 0, 0))]
    elif case == "mismatched":
        runs = [make_run(tmp_path / "a", path_shift_mm=(0, 0.7, 0)),
                make_run(tmp_path / "b", path_shift_mm=(0, -0.7, 0))]
    else:
        runs = [tmp_path / "cavity.npz"]
        write_npz(runs[0], CAVITY, {"mask": np.zeros((2, 2, 2)), "sdf_mm": np.zeros((2, 2, 2)),
                                    "ijk_to_lps": np.eye(4)})
    out_dir = tmp_path / "report"
    code, out, err = _call(capsys, "evaluate", *runs, "--path", path_json, "--out-dir", out_dir)
    assert code == 1
    assert message in err and err.startswith("ctendo: error: ")
    assert "Traceback" not in err and out == ""
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_usage_errors_exit_2(tmp_path, capsys, path_json, two_runs):
    code, _, _ = _call(capsys, "evaluate", two_runs[0], "--path", path_json)  # no --out-dir
    assert code == 2
    code, _, _ = _call(capsys, "evaluate", tmp_path / "run.txt", "--path", path_json,
                       "--out-dir", tmp_path / "r")
    assert code == 2


def test_kinematics_section_and_fig6_from_calibration(tmp_path, capsys, path_json, two_runs):
    calib_data, calibration = tmp_path / "calib-data.npz", tmp_path / "calibration.json"
    assert _call(capsys, "simulate", "calib-data", "--seed", 0, "--out", calib_data)[0] == 0
    assert _call(capsys, "calibrate", calib_data, "--out", calibration)[0] == 0
    calib = json.loads(calibration.read_text())
    out_dir = tmp_path / "report"
    code, _, err = _call(capsys, "evaluate", *two_runs, "--path", path_json, "--calibration",
                         calibration, "--calib-data", calib_data, "--out-dir", out_dir)
    assert code == 0, err
    doc = read_json(out_dir / "metrics.json", METRICS)
    k = doc["kinematics"]
    assert k["theta_rz"] == pytest.approx(calib["theta_rz"])
    assert k["tip_rmse_after_mm"] == pytest.approx(calib["rmse_tip_after_mm"])
    assert k["wrist_rmse_after_mm"] == pytest.approx(calib["rmse_wrist_after_mm"])
    # Fig. 6 recomputes the trajectories: their RMSEs agree with the calibration's.
    assert k["figure_tip_rmse_mm"] == pytest.approx(calib["rmse_tip_after_mm"], rel=1e-6)
    assert k["figure_wrist_rmse_mm"] == pytest.approx(calib["rmse_wrist_after_mm"], rel=1e-6)
    assert (out_dir / "fig6_kinematics.png").read_bytes()[:8] == PNG_MAGIC
    report = (out_dir / "report.md").read_text()
    assert "](fig6_kinematics.png)" in report
    assert f"{calib['rmse_tip_after_mm']:.2f} mm" in report
