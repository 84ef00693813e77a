"""Metrics against hand-computed values on the synthetic runs of conftest.py."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation import geometry, metrics
from ctendo_cli.evaluation.inputs import load_path, load_run


def _evaluate(runs, path_json, **kw):
    args = dict(n_waypoints=7, mm_per_px=0.42, clearance_threshold_mm=0.5,
                path_tolerance_mm=1.0, min_motion_mm=1.0)
    args.update(kw)
    return metrics.evaluate_trials([load_run(r) for r in runs], load_path(path_json), **args)


def test_geometry_closest_points_and_resampling():
    poly = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0]])
    d, c, s = geometry.closest_points_on_polyline(np.array([[5.0, 2, 0], [12, 5, 0],
                                                            [-3, 4, 0]]), poly)
    np.testing.assert_allclose(d, [2.0, 2.0, 5.0])
    np.testing.assert_allclose(c, [[5, 0, 0], [10, 5, 0], [0, 0, 0]])
    np.testing.assert_allclose(s, [5.0, 15.0, 0.0])
    pts, s = geometry.equally_spaced(poly, 5)
    np.testing.assert_allclose(s, [0, 5, 10, 15, 20])
    np.testing.assert_allclose(pts, [[0, 0, 0], [5, 0, 0], [10, 0, 0], [10, 5, 0], [10, 10, 0]])
    # Chunked queries give the same answer as one block.
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5000, 3)) * 5
    full = geometry.closest_points_on_polyline(q, poly)[0]
    old = geometry._CHUNK_ELEMENTS
    geometry._CHUNK_ELEMENTS = 7
    try:
        np.testing.assert_allclose(geometry.closest_points_on_polyline(q, poly)[0], full)
    finally:
        geometry._CHUNK_ELEMENTS = old
    assert geometry.hausdorff(poly, poly + [0, 0, 0.7]) == pytest.approx(0.7)


def test_one_trial_hand_computed(tmp_path, path_json, make_run, base_from_phantom):
    ev = _evaluate([make_run(tmp_path / "run-1")], path_json,
                   q_min=-np.ones(11), q_max=np.ones(11), qd_max=np.full(11, 2.0))
    m = ev.results[0].metrics
    np.testing.assert_allclose(ev.waypoint_arc_mm, np.linspace(0, 30, 7))
    # The offset (0, 0.36, 0.48) has length 0.6 mm; 0.48 mm of it is out of the plane.
    np.testing.assert_allclose(m["waypoint_error_mm"], 0.6, atol=1e-9)
    assert m["waypoint_rmse_mm"] == pytest.approx(0.6)
    assert m["waypoint_max_px"] == pytest.approx(0.6 / 0.42)
    assert m["path_rmse_mm"] == pytest.approx(0.6)
    assert m["path_max_mm"] == pytest.approx(0.6)  # the 3 mm approach is left out ...
    assert m["approach_ticks_excluded"] == 31      # ... x = -3.0 .. 0.0
    assert m["out_of_plane_rmse_mm"] == pytest.approx(0.48)
    assert m["final_error_mm"] == pytest.approx(0.6)
    assert m["min_clearance_mm"] == pytest.approx(-0.1)
    assert m["clearance_violation_ticks"] == 6
    assert m["clearance_violation_time_s"] == pytest.approx(0.6)
    assert m["contact_ticks"] == 1
    assert m["joint_limit_violation_ticks"] == 1
    assert m["speed_limit_violation_ticks"] == 2
    assert (m["n_images"], m["n_detected"]) == (34, 32)
    assert m["recognition_rate_pct"] == pytest.approx(100 * 32 / 34)
    assert m["image_time_mean_s"] == pytest.approx(0.02)
    assert m["tip_localisation_rmse_mm"] == pytest.approx(0.1)
    assert m["solve_time_ms"]["max"] == pytest.approx(5.0)
    assert m["solve_time_ms"]["mean"] == pytest.approx((330 * 1.0 + 5.0) / 331)
    assert m["status_counts"] == {"hold": 5, "ok": 306, "reached": 20}
    assert m["success"] is True and m["time_to_target_s"] == pytest.approx(33.0)
    assert m["final_status"] == "reached"  # the last tick's status (run.json has none)
    # The waypoints lie on the plane's x axis; the closest trace points 0.6 mm beside them.
    np.testing.assert_allclose(ev.waypoints_phantom[:, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(ev.results[0].waypoint_closest_phantom - ev.waypoints_phantom,
                               np.tile([0.0, 0.36, 0.48], (7, 1)), atol=1e-9)


def test_summary_over_trials(path_json, two_runs):
    ev = _evaluate(two_runs, path_json)
    s = ev.summary
    assert s["n_trials"] == 2 and s["n_success"] == 2 and s["success_rate_pct"] == 100.0
    np.testing.assert_allclose(s["waypoint_rmse_over_trials_mm"], np.sqrt(0.5), atol=1e-9)
    assert s["waypoint_rmse_mm"] == pytest.approx(np.sqrt(0.5))
    assert s["mean_of_waypoint_rmse_mm"] == pytest.approx(np.sqrt(0.5))
    assert s["max_waypoint_error_mm"] == pytest.approx(0.8)
    assert s["per_metric"]["waypoint_rmse_mm"]["mean"] == pytest.approx(0.7)
    assert s["per_metric"]["out_of_plane_rmse_mm"]["mean"] == pytest.approx(0.24)
    assert s["recognition_rate_pct"] == pytest.approx(100 * 64 / 68)
    assert s["clearance_violation_ticks"] == 12
    assert s["joint_limit_violation_ticks"] is None  # no limits given


def test_error_cases(tmp_path, path_json, two_runs, make_run, base_from_phantom):
    with pytest.raises(CtendoError, match="empty"):
        load_run(make_run(tmp_path / "empty", n_samples=0))
    with pytest.raises(CtendoError, match="never started: the tip moved"):
        _evaluate([make_run(tmp_path / "still", moving=False)], path_json)
    with pytest.raises(CtendoError, match="never started: every tick has status hold"):
        _evaluate([make_run(tmp_path / "held", all_hold=True)], path_json)
    with pytest.raises(CtendoError, match="different path than"):
        _evaluate([make_run(tmp_path / "other", path_shift_mm=(0, 5.0, 0))], path_json)
    a = make_run(tmp_path / "a", path_shift_mm=(0, 0.7, 0))
    b = make_run(tmp_path / "b", path_shift_mm=(0, -0.7, 0))
    with pytest.raises(CtendoError, match="runs followed different paths"):
        _evaluate([a, b], path_json)
    # A trial whose true bench pose differs is scored in its own phantom frame.
    moved = make_run(tmp_path / "moved", base_from_phantom=frames.trans(0, 0, 0.9)
                     @ base_from_phantom)
    ev = _evaluate([two_runs[0], moved], path_json)
    np.testing.assert_allclose(ev.summary["waypoint_rmse_over_trials_mm"], 0.6, atol=1e-9)


def test_volume_sampled_on_the_plane_lands_where_the_voxels_are():
    from ctendo_cli.evaluation.figures import sample_on_plane

    # 0.5 mm voxels from (-10, -10, -10) LPS; the mask is 1 where x > 2 and y < -1 mm.
    ijk_to_lps = frames.trans(-10.0, -10.0, -10.0) @ np.diag([0.5, 0.5, 0.5, 1.0])
    k, j, i = np.meshgrid(np.arange(40), np.arange(40), np.arange(40), indexing="ij")
    x, y = -10.0 + 0.5 * i, -10.0 + 0.5 * j
    mask = ((x > 2.0) & (y < -1.0)).astype(np.uint8)
    # Plane frame: rotated 90 deg about z (plane x = LPS y, plane y = -LPS x), origin at 0.
    ct_from_plane = frames.rot_z(np.pi / 2)
    img = sample_on_plane(mask, ijk_to_lps, ct_from_plane, x_range_mm=(-5.0, 5.0),
                          y_range_mm=(-5.0, 5.0), spacing_mm=0.25, kind="mask")
    xs = -5.0 + (np.arange(img.image.shape[1]) + 0.5) * 0.25
    ys = -5.0 + (np.arange(img.image.shape[0]) + 0.5) * 0.25
    px, py = np.meshgrid(xs, ys)
    lps_x, lps_y = -py, px
    expect = (lps_x > 2.0 + 0.3) & (lps_y < -1.0 - 0.3)
    away = (np.abs(lps_x - 2.0) > 0.3) & (np.abs(lps_y + 1.0) > 0.3)
    np.testing.assert_array_equal(img.image[away] > 0.5, expect[away])
