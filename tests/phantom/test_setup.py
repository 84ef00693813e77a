import numpy as np

from ctendo_cli import frames
from ctendo_cli.phantom.setup import default_setup, load_setup_config


def test_default_setup_is_rigid_and_matches_config():
    s = default_setup()
    for T in (s.base_from_phantom, s.phantom_from_carm, s.base_from_camera, s.base_from_carm):
        assert frames.is_rigid(T)
    cfg = load_setup_config()
    np.testing.assert_allclose(frames.apply(s.base_from_phantom, [0, 0, 0]), cfg.nostril_in_base_mm)
    # the camera looks at the nostril
    cam_z = s.base_from_camera[:3, 2]
    to_nostril = np.asarray(cfg.nostril_in_base_mm) - s.base_from_camera[:3, 3]
    assert np.dot(cam_z, to_nostril / np.linalg.norm(to_nostril)) > 0.999


def test_carm_pixel_pitch_and_rays_are_consistent():
    s = default_setup()
    c = s.carm
    uv = c.project(np.array([[0.0, 0.0, 0.0], [42.0, 0.0, 0.0], [0.0, 4.2, 0.0]]))
    np.testing.assert_allclose(uv[0], c.principal_point_px)
    np.testing.assert_allclose(uv[1] - uv[0], [100.0, 0.0])  # 0.42 mm per px at the isocentre
    np.testing.assert_allclose(uv[2] - uv[0], [0.0, 10.0])
    # a point above the isocentre plane is magnified (closer to the source)
    assert c.project(np.array([[42.0, 0.0, 50.0]]))[0, 0] - uv[0, 0] > 100.0
    src, d = c.rays(np.array([[10.0, 300.0], [400.0, 20.0]]))
    p = src + 700.0 * d  # points along the rays project back onto the same pixels
    np.testing.assert_allclose(c.project(p), [[10.0, 300.0], [400.0, 20.0]], atol=1e-9)


def test_image_plane_is_nearly_parallel_to_gamma_p():
    s = default_setup()
    tilt = np.degrees(np.arccos(s.phantom_from_carm[2, 2]))
    assert 0.0 < tilt < 1.0
