import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.segmentation.sdf import SignedDistanceField


def _linear_field(ijk_to_lps, coef, offset):
    k, j, i = np.meshgrid(*(np.arange(n) for n in (12, 13, 14)), indexing="ij")
    pts = np.stack([i, j, k, np.ones_like(i)], -1) @ ijk_to_lps.T
    return (pts[..., :3] @ coef + offset).astype(np.float32)


@pytest.mark.parametrize("oblique", [False, True])
def test_trilinear_reproduces_linear_fields_and_gradients(oblique):
    ijk_to_lps = np.diag([0.5, 0.6, 0.8, 1.0])
    ijk_to_lps[:3, 3] = [-3.0, 2.0, 7.0]
    if oblique:
        ijk_to_lps = frames.rot_z(0.4) @ frames.rot_x(0.2) @ ijk_to_lps
    coef = np.array([0.7, -0.4, 0.2])
    sdf = SignedDistanceField(_linear_field(ijk_to_lps, coef, 1.5), ijk_to_lps)
    rng = np.random.default_rng(0)
    ijk = rng.uniform(0.5, 10.5, size=(40, 3))
    pts = frames.apply(ijk_to_lps, ijk)
    d, g = sdf.distance_and_gradient(pts)
    np.testing.assert_allclose(d, pts @ coef + 1.5, atol=1e-5)
    np.testing.assert_allclose(sdf.distance(pts), d, atol=1e-9)
    np.testing.assert_allclose(g, np.broadcast_to(coef, g.shape), atol=1e-5)


def test_gradient_matches_finite_differences_of_the_interpolant():
    rng = np.random.default_rng(1)
    vol = rng.normal(size=(8, 9, 10)).astype(np.float32)
    A = np.diag([0.5, 0.5, 0.7, 1.0])
    sdf = SignedDistanceField(vol, A)
    p = frames.apply(A, rng.uniform(1.2, 6.8, size=(20, 3)))
    _, g = sdf.distance_and_gradient(p)
    h = 1e-5
    fd = np.column_stack([(sdf.distance(p + h * e) - sdf.distance(p - h * e)) / (2 * h)
                          for e in np.eye(3)])
    np.testing.assert_allclose(g, fd, atol=2e-3)


def test_points_outside_the_grid_are_invalid():
    sdf = SignedDistanceField(np.ones((4, 4, 4), np.float32), np.eye(4), outside_mm=-50.0)
    d, g = sdf.distance_and_gradient(np.array([[1.0, 1.0, 1.0], [10.0, 1.0, 1.0], [-0.5, 1, 1]]))
    np.testing.assert_array_equal(d, [1.0, -50.0, -50.0])
    np.testing.assert_array_equal(g[1:], 0.0)
