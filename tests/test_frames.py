import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ctendo_cli import frames


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_inverse_composes_to_identity(seed):
    T = frames.random_rigid(np.random.default_rng(seed))
    assert frames.is_rigid(T)
    np.testing.assert_allclose(T @ frames.invert(T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(frames.invert(T), np.linalg.inv(T), atol=1e-10)


def test_apply_matches_homogeneous_product():
    rng = np.random.default_rng(1)
    T = frames.random_rigid(rng)
    p = rng.normal(size=(5, 3))
    ph = np.c_[p, np.ones(5)] @ T.T
    np.testing.assert_allclose(frames.apply(T, p), ph[:, :3], atol=1e-12)
    np.testing.assert_allclose(frames.apply(T, p[0]), ph[0, :3], atol=1e-12)


def test_elementary_rotations_are_right_handed():
    np.testing.assert_allclose(frames.apply(frames.rot_z(np.pi / 2), [1, 0, 0]), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(frames.apply(frames.rot_x(np.pi / 2), [0, 1, 0]), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(frames.apply(frames.rot_y(np.pi / 2), [0, 0, 1]), [1, 0, 0], atol=1e-15)


def test_rotvec_and_angle_agree():
    R = frames.rotvec_to_matrix([0.0, 0.0, 0.3])
    np.testing.assert_allclose(R, frames.rot_z(0.3)[:3, :3], atol=1e-15)
    assert frames.rotation_angle(R) == pytest.approx(0.3)


def test_plane_frame_axes_and_errors():
    o, a, b = np.array([1.0, 2, 3]), np.array([11.0, 2, 3]), np.array([5.0, 9, 3])
    ref_from_plane = frames.plane_frame(o, a, b)
    assert frames.is_rigid(ref_from_plane)
    plane_from_ref = frames.invert(ref_from_plane)
    pa, pb = frames.apply(plane_from_ref, np.array([a, b]))
    np.testing.assert_allclose(pa, [10, 0, 0], atol=1e-12)
    assert pb[1] > 0 and abs(pb[2]) < 1e-12
    with pytest.raises(ValueError, match="collinear"):
        frames.plane_frame(o, a, o + 2 * (a - o))
    with pytest.raises(ValueError, match="coincide"):
        frames.plane_frame(o, o, b)


def test_lps_ras_flip_is_an_involution():
    p = np.array([[1.0, -2.0, 3.0]])
    np.testing.assert_array_equal(frames.lps_to_ras(p), [[-1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(frames.ras_to_lps(frames.lps_to_ras(p)), p)


def test_frame_transform_checks_inner_names():
    rng = np.random.default_rng(2)
    a = frames.FrameTransform("base", "phantom", frames.random_rigid(rng))
    b = frames.FrameTransform("phantom", "carm", frames.random_rigid(rng))
    ab = a @ b
    assert ab.name == "base_from_carm"
    np.testing.assert_allclose(ab.matrix, a.matrix @ b.matrix)
    with pytest.raises(ValueError, match="inner frames"):
        b @ a
    np.testing.assert_allclose((ab @ ab.inv()).matrix, np.eye(4), atol=1e-12)
    assert frames.FrameTransform.from_dict(ab.to_dict()).name == ab.name


def test_invert_refuses_a_scaled_matrix():
    with pytest.raises(ValueError, match="rigid"):
        frames.invert(np.diag([0.5, 0.5, 0.6, 1.0]))
