import json

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.io.ply import read_line_set
from ctendo_cli.io.slicer import read_markups, write_fiducials
from ctendo_cli.planning.path_io import load_path


def _plan(run_cli, cavity, landmarks, out, *extra):
    return run_cli("plan", cavity, "--landmarks", landmarks, "--out", out, *extra)


def test_cli_writes_path_markups_and_ply_that_round_trip(cavity_case, run_cli, tmp_path):
    cavity, landmarks, sdf, lm = cavity_case
    out = tmp_path / "plan" / "path.json"
    r = _plan(run_cli, cavity, landmarks, out, "--seed", "3", "--planner", "rrt")
    assert r.exit_code == 0, r.output
    p = load_path(out)
    assert p.planner == "rrt" and p.seed == 3
    assert p.d_o_mm == 0.5 and p.scope_radius_mm == 1.5  # endoscope config defaults
    np.testing.assert_allclose(p.landmarks_lps["target"], lm["target"])
    curve = read_markups(tmp_path / "plan" / "path.mrk.json")
    assert curve[0]["type"] == "Curve"
    np.testing.assert_allclose(curve[0]["points_lps"], p.waypoints_lps, atol=1e-9)
    pts, edges = read_line_set(tmp_path / "plan" / "path.ply")
    np.testing.assert_allclose(pts, p.waypoints_lps, atol=1e-9)
    assert len(edges) == p.n - 1
    doc = json.loads(out.read_text())
    assert doc["manifest"]["config"]["plan"]["planner"] == "rrt"
    assert doc["manifest"]["seed"] == 3
    # same seed -> same waypoints (a second run, same process)
    out2 = tmp_path / "again" / "path.json"
    assert _plan(run_cli, cavity, landmarks, out2, "--seed", "3", "--planner", "rrt").exit_code == 0
    np.testing.assert_array_equal(load_path(out2).waypoints_lps, p.waypoints_lps)


def test_ras_landmarks_and_custom_labels_give_the_same_plan(cavity_case, run_cli, tmp_path):
    cavity, landmarks, _, lm = cavity_case
    ras = {"coordinateSystem": "RAS", "points": {
        "N": frames.lps_to_ras(lm["nostril"][None])[0].tolist(),
        "O": frames.lps_to_ras(lm["ostium"][None])[0].tolist(),
        "T": frames.lps_to_ras(lm["target"][None])[0].tolist()}}
    (tmp_path / "lm.json").write_text(json.dumps(ras))
    a, b = tmp_path / "a" / "path.json", tmp_path / "b" / "path.json"
    assert _plan(run_cli, cavity, landmarks, a).exit_code == 0
    r = _plan(run_cli, cavity, tmp_path / "lm.json", b, "--nostril-label", "N",
              "--ostium-label", "O", "--target-label", "T")
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(load_path(b).waypoints_lps, load_path(a).waypoints_lps, atol=1e-6)


def _moved(tmp_path, lm, **moves):
    pts = {k: v.copy() for k, v in lm.items()}
    pts.update({k: np.asarray(v, float) for k, v in moves.items()})
    f = tmp_path / "moved.mrk.json"
    write_fiducials(f, pts)
    return f


def _assert_failed(r, out, *phrases):
    assert r.exit_code == 1, r.output
    text = " ".join(r.output.split())
    for ph in phrases:
        assert ph in text, text
    assert not out.parent.exists() or not any(out.parent.iterdir())


def test_collinear_landmarks_exit_1(cavity_case, run_cli, tmp_path):
    cavity, _, _, lm = cavity_case
    mid = 0.5 * (lm["nostril"] + lm["ostium"])
    f = _moved(tmp_path, lm, target=mid + 0.1)  # practically on the nostril-ostium line
    out = tmp_path / "o" / "path.json"
    _assert_failed(_plan(run_cli, cavity, f, out), out, "collinear", "gamma_p")


def test_landmark_inside_bone_names_it_and_the_nearest_valid_point(cavity_case, run_cli, tmp_path):
    cavity, _, sdf, lm = cavity_case
    # 1 mm outside the lateral wall of the passage (x = 4.5), in the wall tissue
    f = _moved(tmp_path, lm, nostril=[5.5, -36.0, 0.0])
    out = tmp_path / "o" / "path.json"
    r = _plan(run_cli, cavity, f, out)
    _assert_failed(r, out, "landmark 'nostril' (nostril)", "outside the air cavity",
                   "clearance -", "nearest valid point on the plane: LPS")


def test_target_outside_the_sinus_exit_1(cavity_case, run_cli, tmp_path):
    cavity, _, _, lm = cavity_case
    f = _moved(tmp_path, lm, target=[41.0, 6.0, 2.0])  # beyond the sinus's lateral wall
    out = tmp_path / "o" / "path.json"
    _assert_failed(_plan(run_cli, cavity, f, out), out, "landmark 'target' (target)",
                   "outside the air cavity")


def test_blocked_ostium_exit_1_names_the_segment(blocked_case, run_cli, tmp_path):
    cavity, landmarks, _, _ = blocked_case
    out = tmp_path / "o" / "path.json"
    _assert_failed(_plan(run_cli, cavity, landmarks, out), out, "segment ostium->target",
                   "no collision-free path", "blocked ostium")


def test_missing_label_and_usage_errors(cavity_case, run_cli, tmp_path):
    cavity, landmarks, _, _ = cavity_case
    out = tmp_path / "o" / "path.json"
    _assert_failed(_plan(run_cli, cavity, landmarks, out, "--target-label", "tgt"), out,
                   "no landmark labelled 'tgt' (target)", "'nostril', 'ostium', 'target'")
    assert _plan(run_cli, cavity, landmarks, out, "--planner", "prm").exit_code == 2
    assert _plan(run_cli, cavity, landmarks, tmp_path / "o" / "path.txt").exit_code == 2


@pytest.mark.parametrize("planner", ["bitstar", "informedrrtstar"])
def test_cli_optimizing_planners_write_valid_json(cavity_case, run_cli, tmp_path, planner):
    cavity, landmarks, sdf, _ = cavity_case
    out = tmp_path / "path.json"
    r = _plan(run_cli, cavity, landmarks, out, "--planner", planner, "--time-budget", "0.3")
    assert r.exit_code == 0, r.output
    p = load_path(out)
    assert p.planner == planner and p.min_clearance_mm >= 2.0
    assert all(s["terminated_by"] in ("iterations", "time", "solution")
               for s in p.details["segments"])
