"""Plans on the project's seeded phantom (true air cavity, coarse 1 mm grid for speed)."""

import numpy as np
import pytest

from plan_synthetic import dense_segment_clearance
from ctendo_cli.errors import CtendoError
from ctendo_cli.phantom.anatomy import CAVITY, build_anatomy
from ctendo_cli.segmentation.distance import signed_distance_mm
from ctendo_cli.planning.planner import PlanConfig, plan_path
from ctendo_cli.segmentation.sdf import SignedDistanceField


def _phantom(seed, **kw):
    a = build_anatomy(seed, spacing_mm=1.0, **kw)
    sdf = SignedDistanceField(signed_distance_mm(a.labels == CAVITY, a.spacing_mm), a.ijk_to_lps)
    return sdf, a.landmarks_lps


@pytest.mark.parametrize("phantom_seed", [0, 1, 2])
def test_default_planner_succeeds_on_phantoms(phantom_seed):
    sdf, lm = _phantom(phantom_seed)
    for seed in range(4):
        p = plan_path(sdf, lm, config=PlanConfig(), d_o_mm=0.5, scope_radius_mm=1.5,
                      max_curvature_per_mm=0.0785, seed=seed)
        assert dense_segment_clearance(sdf, p.waypoints_lps) >= 2.0
        np.testing.assert_allclose(p.waypoints_lps[[0, -1]], [lm["nostril"], lm["target"]])
        assert p.details["reproducible"]


def test_blocked_ostium_phantom_exit_message():
    sdf, lm = _phantom(3, block_ostium=True)
    with pytest.raises(CtendoError, match=r"landmark 'ostium' \(ostium\).*blocked ostium\?"):
        plan_path(sdf, lm, config=PlanConfig(), d_o_mm=0.5, scope_radius_mm=1.5, seed=0)
