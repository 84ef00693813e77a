"""`ctendo simulate calib-data`, `ctendo calibrate FILE.npz` / `calibrate kinematics`, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctendo_cli.phantom.setup import default_setup


@pytest.fixture(scope="module")
def sim_file(tmp_path_factory):
    from ctendo_cli.cli.main import run

    d = tmp_path_factory.mktemp("calib")
    out = d / "calib-data.npz"
    with pytest.raises(SystemExit) as exc:
        run(["simulate", "calib-data", "--seed", "0", "--out", str(out)])
    assert exc.value.code == 0
    return out


def test_simulate_is_deterministic(sim_file, run_cli, tmp_path):
    again = tmp_path / "again.npz"
    code, out, _ = run_cli("simulate", "calib-data", "--seed", "0", "--out", str(again))
    assert code == 0 and out.strip() == str(again)
    assert again.read_bytes() == sim_file.read_bytes()


@pytest.mark.parametrize("spelling", [(), ("kinematics",)])
def test_calibrate_both_spellings(spelling, sim_file, run_cli, tmp_path):
    out = tmp_path / "calibration.json"
    code, stdout, stderr = run_cli("calibrate", *spelling, str(sim_file), "--out", str(out))
    assert code == 0, stderr
    assert stdout.strip() == str(out)
    assert "before" in stderr and "after" in stderr and "theta_rz" in stderr
    doc = json.loads(out.read_text())
    assert doc["schema"] == "ctendo.calibration/1"
    assert abs(doc["theta_rz"] - 0.0597) < 0.002
    np.testing.assert_allclose(doc["k_c"], [0.7255, 0.7255, 0.3435, 0.7793], atol=0.01)
    assert doc["rmse_tip_after_mm"] < doc["rmse_tip_before_mm"] / 10
    assert doc["n_poses"] > 100 and 1.0 <= doc["condition_number"] < 100
    assert set(doc["std_error"]) == {"theta_rz", "k_c1", "k_c2", "k_c3", "k_c4"}
    # The camera pose implied by arm FK + base markers matches the bench's truth.
    truth = default_setup().base_from_camera
    est = np.array(doc["base_from_camera"])
    assert np.abs(est[:3, 3] - truth[:3, 3]).max() < 0.5
    assert np.abs(est[:3, :3] - truth[:3, :3]).max() < 1e-3
    from ctendo_cli.kinematics.system import load_compensation

    assert load_compensation(out).theta_rz == doc["theta_rz"]


def _corrupt(sim_file, tmp_path, write_calib_file, edit):
    from ctendo_cli.io.artifacts import CALIB_DATA, read_npz

    art = read_npz(sim_file, CALIB_DATA)
    arrays = {k: v.copy() for k, v in art.arrays.items()}
    edit(arrays)
    return write_calib_file(tmp_path / "bad.npz", arrays, art.meta)


@pytest.mark.parametrize("edit, message", [
    (lambda a: a["wrist_marker_camera"].__setitem__((0, 0), np.nan), "wrist_marker_camera: contains NaN"),
    (lambda a: a.__setitem__("q_cmd", a["q_cmd"][:, :7]), "q_cmd: expected shape Nx11"),
    (lambda a: a.__setitem__("tip_marker_camera", a["tip_marker_camera"][:-1]),
     "tip_marker_camera: expected shape"),
    (lambda a: [a.__setitem__(k, a[k][:4]) for k in list(a) if k != "base_markers_endo"],
     "too few poses"),
])
def test_bad_data_exit_1_nothing_written(edit, message, sim_file, tmp_path, run_cli,
                                         write_calib_file):
    bad = _corrupt(sim_file, tmp_path, write_calib_file, edit)
    out = tmp_path / "calibration.json"
    code, stdout, stderr = run_cli("calibrate", str(bad), "--out", str(out))
    assert code == 1
    assert message in stderr and str(bad) in stderr
    assert "Traceback" not in stderr and stdout == ""
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]


def test_wrong_schema_and_missing_file(tmp_path, run_cli):
    from ctendo_cli.io.artifacts import CAVITY, write_npz

    other = tmp_path / "cavity.npz"
    write_npz(other, CAVITY, {"mask": np.zeros((2, 2, 2)), "sdf_mm": np.zeros((2, 2, 2)),
                              "ijk_to_lps": np.eye(4)})
    out = tmp_path / "calibration.json"
    code, _, stderr = run_cli("calibrate", str(other), "--out", str(out))
    assert code == 1 and "wrong kind of file" in stderr and not out.exists()
    code, _, stderr = run_cli("calibrate", str(tmp_path / "nope.npz"), "--out", str(out))
    assert code == 1 and "not found" in stderr and not out.exists()
    code, _, _ = run_cli("calibrate", str(other), "--out", str(tmp_path / "x.txt"))
    assert code == 2
