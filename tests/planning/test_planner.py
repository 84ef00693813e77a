import numpy as np
import pytest

from plan_synthetic import dense_segment_clearance
from ctendo_cli.errors import CtendoError
from ctendo_cli.planning.plane import PlaneClearance, lps_to_plane
from ctendo_cli.planning.planner import PlanConfig, _runs, plan_path
from ctendo_cli.planning.reference import reference_path
from ctendo_cli.planning.validity import PlaneValidity

REQ = dict(d_o_mm=0.5, scope_radius_mm=1.5)


@pytest.mark.parametrize("planner", ["rrt", "rrtconnect", "bitstar"])
def test_path_keeps_clearance_everywhere_and_passes_the_ostium(cavity_case, planner):
    _, _, sdf, lm = cavity_case
    p = plan_path(sdf, lm, config=PlanConfig(planner=planner), max_curvature_per_mm=0.0785,
                  seed=1, **REQ)
    # independent dense check on the 3-D field, every waypoint and every segment
    assert dense_segment_clearance(sdf, p.waypoints_lps) >= 2.0
    assert p.min_clearance_mm >= 2.0 and p.required_clearance_mm == 2.0
    np.testing.assert_allclose(p.waypoints_lps[0], lm["nostril"], atol=1e-9)
    np.testing.assert_allclose(p.waypoints_lps[-1], lm["target"], atol=1e-9)
    assert np.linalg.norm(p.waypoints_lps - lm["ostium"], axis=1).min() <= 1.0 + 0.5
    steps = np.linalg.norm(np.diff(p.waypoints_lps, axis=0), axis=1)
    assert steps.max() <= 1.0 + 1e-9 and steps.min() > 0.9
    # waypoints lie on gamma_p, and plane and LPS coordinates agree
    back = lps_to_plane(p.ct_from_plane, p.waypoints_lps)
    np.testing.assert_allclose(back, p.waypoints_plane, atol=1e-9)
    n = np.cross(lm["ostium"] - lm["nostril"], lm["target"] - lm["nostril"])
    assert np.abs((p.waypoints_lps - lm["nostril"]) @ (n / np.linalg.norm(n))).max() < 1e-9
    # curvature flags follow the endoscope's limit
    np.testing.assert_array_equal(p.curvature_exceeded, p.curvature_per_mm > 0.0785)
    assert p.curvature_exceeded.any()  # the ostium turn is sharper than the flexible section


def test_same_seed_same_path_other_seed_other_search(cavity_case):
    _, _, sdf, lm = cavity_case
    cfg = PlanConfig(planner="rrt", time_budget_s=5.0)  # the clock never decides here
    a = plan_path(sdf, lm, config=cfg, seed=7, **REQ)
    b = plan_path(sdf, lm, config=cfg, seed=7, **REQ)
    c = plan_path(sdf, lm, config=cfg, seed=8, **REQ)
    np.testing.assert_array_equal(a.waypoints_lps, b.waypoints_lps)
    assert a.details["raw_length_mm"] == b.details["raw_length_mm"]
    assert c.details["raw_length_mm"] != a.details["raw_length_mm"]


def test_length_within_3_percent_of_the_grid_optimum(cavity_case):
    _, _, sdf, lm = cavity_case
    ref = reference_path(sdf, lm, required_mm=2.0, spacing_mm=0.1)
    assert dense_segment_clearance(sdf, __import__("ctendo_cli.planning.plane", fromlist=["x"])
                                   .plane_to_lps(ref.ct_from_plane, ref.xy)) >= 2.0 - 0.011
    for seed in (0, 1, 2):
        p = plan_path(sdf, lm, config=PlanConfig(planner="rrtconnect"), seed=seed, **REQ)
        assert p.length_mm <= 1.03 * ref.length_mm
        assert p.length_mm >= 0.99 * ref.length_mm  # sanity: not shorter than the optimum


def test_larger_clearance_moves_the_path_away_from_walls(cavity_case):
    _, _, sdf, lm = cavity_case
    p = plan_path(sdf, lm, config=PlanConfig(), d_o_mm=0.6, scope_radius_mm=1.5, seed=0)
    assert dense_segment_clearance(sdf, p.waypoints_lps) >= 2.1
    with pytest.raises(CtendoError, match=r"landmark 'ostium' \(ostium\).*clearance 3\.5\d mm"):
        plan_path(sdf, lm, config=PlanConfig(), d_o_mm=2.0, scope_radius_mm=1.5, seed=0)


def test_no_path_within_the_budget_names_the_segment(cavity_case):
    _, _, sdf, lm = cavity_case
    with pytest.raises(CtendoError, match=r"segment nostril->ostium: planner rrt found no path"):
        plan_path(sdf, lm, config=PlanConfig(planner="rrt", time_budget_s=1e-6), seed=0, **REQ)


def test_edge_check_cannot_cross_a_thin_wall():
    # two chambers split by a 0.3 mm wall: clearance |x| - 0.15 on each side (1-Lipschitz)
    g = 0.2
    xs = np.arange(-10, 10 + g / 2, g)
    vals = np.tile(np.abs(xs) - 0.15, (len(xs), 1))
    img = PlaneClearance(vals, -10.0, -10.0, g, np.eye(4), 1.0)
    v = PlaneValidity(img, 2.0, margin_mm=0.1)
    assert v.state_ok(-5.0, 0.0) and v.state_ok(5.0, 0.0)
    assert not v.motion_ok(-5.0, 0.0, 5.0, 0.0)
    assert v.motion_ok(-5.0, -3.0, -5.0, 3.0)
    # the step guarantee: any accepted edge keeps >= required on a dense resampling
    rng = np.random.default_rng(0)
    for _ in range(300):
        a, b = rng.uniform(-9, 9, size=(2, 2))
        if v.motion_ok(*a, *b):
            t = np.linspace(0, 1, 2000)[:, None]
            assert img(a + t * (b - a)).min() >= 2.0


def test_curvature_flag_runs_span_first_to_last_flagged_sample():
    arc = np.arange(8.0) * 1.5
    assert _runs(arc, np.array([0, 1, 1, 0, 0, 1, 0, 1], bool)) == [[1.5, 3.0], [7.5, 7.5], [10.5, 10.5]]
    assert _runs(arc, np.ones(8, bool)) == [[0.0, 10.5]]
    assert _runs(arc, np.zeros(8, bool)) == []
