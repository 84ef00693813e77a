"""X-ray simulator: DRR line integrals, the tube profile, truth, determinism, bead images."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.phantom import xray
from ctendo_cli.phantom.image_points import simulate_image_points
from ctendo_cli.phantom.setup import default_setup
from ctendo_cli.vision.synth import HuVolume, synthetic_head_ct


@pytest.fixture(scope="module")
def sim():
    ct, ct_from_phantom = synthetic_head_ct(np.random.default_rng(5), spacing_mm=2.0)
    return xray.XraySimulator(ct, default_setup(), ct_from_phantom)


def _water_box(thickness_mm: float = 40.0, spacing: float = 1.0):
    """Water slab (HU 0) of ``thickness_mm`` along phantom z, 80 x 80 mm, in air; CT == phantom."""
    n = (int(100 / spacing), int(100 / spacing), int((thickness_mm + 20) / spacing))
    hu = np.full((n[2], n[1], n[0]), -1000.0, dtype=np.float32)
    z = (np.arange(n[2]) + 0.5) * spacing - (thickness_mm + 20) / 2
    hu[np.abs(z) < thickness_mm / 2] = 0.0
    ijk_to_lps = frames.trans(30 - 50 + spacing / 2, -50 + spacing / 2, z[0]) @ np.diag([spacing] * 3 + [1])
    return HuVolume(hu, ijk_to_lps), np.eye(4)


def test_drr_line_integral_of_a_water_slab():
    setup = default_setup()
    ct, ct_from_phantom = _water_box(40.0)
    sim = xray.XraySimulator(ct, setup, ct_from_phantom)
    mu_w = sim.config.mu_water_per_mm
    c = sim.drr[250:262, 250:262].mean()
    # The rays at the centre cross the slab almost normally (tilt < 0.5 deg): mu * 40 mm.
    assert c == pytest.approx(mu_w * 40.0, rel=0.03)
    # Outside the 80 mm slab footprint (|x| > 40 mm from the isocentre) the rays meet only air.
    assert sim.drr[256, 5] == pytest.approx(0.0, abs=1e-3)


def test_tube_profile_chord_length():
    acc = np.zeros((64, 64), dtype=np.float32)
    mask = np.zeros_like(acc, dtype=bool)
    uv = np.array([[-10.0, 32.0], [40.0, 32.0]])
    xray.add_tube(acc, uv, np.array([4.0, 4.0]), 1.5, 1.0, None, mask)
    # Centre line: chord 2 r = 3 mm; at 2 px of a 4 px radius: 2 r sqrt(1 - 1/4).
    assert acc[32, 20] == pytest.approx(3.0, rel=1e-5)
    assert acc[34, 20] == pytest.approx(3.0 * np.sqrt(0.75), rel=1e-5)
    assert acc[37, 20] == 0.0 and not mask[37, 20] and mask[35, 20]
    # Hemispherical end cap: zero beyond tip + r.
    assert acc[32, 45] == 0.0 and acc[32, 43] > 0.0


def test_render_truth_and_determinism(sim):
    rng = np.random.default_rng(3)
    cl = frames.apply(sim.setup.base_from_phantom, xray.random_centerline_phantom(rng))
    a = sim.render(cl, 1.5, np.random.default_rng(9))
    b = sim.render(cl, 1.5, np.random.default_rng(9))
    assert a.image.dtype == np.float32 and a.image.shape == (512, 512)
    assert np.array_equal(a.image, b.image)
    tip = sim.carm.project(frames.apply(frames.invert(sim.setup.base_from_carm), cl[-1:]))[0]
    assert np.allclose(a.tip_uv, tip)
    assert a.tip_visible
    v, u = np.round(a.tip_uv[::-1]).astype(int)
    assert a.mask[v, u]
    # The scope is dark: its pixels are darker than the frame without it.
    c = sim.render(cl, 1.5, np.random.default_rng(9), scope=False)
    assert np.isnan(c.tip_uv).all() and not c.mask.any()
    assert a.image[a.mask].mean() < c.image[a.mask].mean() - 0.05
    # The override of the C-arm pose moves the projection.
    shifted = frames.invert(sim.setup.base_from_carm) @ frames.trans(10.0, 0, 0)
    d = sim.render(cl, 1.5, np.random.default_rng(9), carm_from_base=frames.trans(-4.2, 0, 0)
                   @ frames.invert(sim.setup.base_from_carm))
    assert d.tip_uv[0] == pytest.approx(a.tip_uv[0] - 4.2 / 0.42 * 600 / (600 - frames.apply(
        frames.invert(sim.setup.base_from_carm), cl[-1:])[0, 2]), abs=1e-6)
    del shifted


def test_occluders_and_hidden_tip(sim):
    rng = np.random.default_rng(4)
    cl = frames.apply(sim.setup.base_from_phantom, xray.random_centerline_phantom(rng))
    tip = sim.project_base(cl[-1:])[0][0]
    plain = sim.render(cl, 1.5, np.random.default_rng(1), randomize=False)
    hidden = sim.render(cl, 1.5, np.random.default_rng(1), randomize=False,
                        occlusion=xray.Occlusion.hiding_tip(tip))
    v, u = np.round(tip[::-1]).astype(int)
    assert hidden.image[v - 3:v + 4, u - 3:u + 4].mean() < plain.image[v - 3:v + 4, u - 3:u + 4].mean()
    occ = xray.random_occlusion(np.random.default_rng(2), sim.config.model_copy(update={
        "p_polyp": 1.0, "p_instrument": 1.0, "p_fluid": 1.0, "p_tip_cover": 1.0}), tip, (512, 512), 0.42)
    assert len(occ.instruments) == 1 and len(occ.blobs) >= 3


def test_path_centerline_follows_the_path():
    wp = np.column_stack([np.linspace(0, 60, 13), np.linspace(0, 10, 13)])
    cl = xray.path_centerline_phantom(wp, 30.0)
    assert cl.shape == (64, 3)
    seg = np.linalg.norm(np.diff(cl, axis=0), axis=1).sum()
    assert seg == pytest.approx(180.0 + 30.0, rel=1e-6)
    assert np.allclose(cl[-1, :2], [30.0 * 60 / np.hypot(60, 10), 30.0 * 10 / np.hypot(60, 10)])


def test_image_points_project_through_the_true_carm():
    setup = default_setup()
    res = simulate_image_points(setup, np.random.default_rng(0), noise_px=0.2, n_outliers=3)
    plane, det, out = res["plane_mm"], res["image_px"], res["outlier"]
    assert len(plane) > 100 and out.sum() == 3
    truth = setup.image_from_phantom_points(np.column_stack([plane, np.zeros(len(plane))]))
    err = np.linalg.norm(det - truth, axis=1)
    assert np.all(err[out] >= 4.0)
    assert 0.15 < np.sqrt(np.mean(err[~out] ** 2) / 2) < 0.25
    # 0.42 mm per pixel at the isocentre: neighbouring beads 10 mm apart are ~23.8 px apart.
    d = np.linalg.norm(truth[1] - truth[0])
    assert d == pytest.approx(10.0 / 0.42, rel=0.02)
