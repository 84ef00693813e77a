"""A scope with a flat distal face: configs/endoscope.toml's distal_end, which the X-ray
renderer draws and the tip detector follows (the tip: the cap's centre or the face's)."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.kinematics.endoscope_config import load_endoscope_config
from ctendo_cli.phantom import xray
from ctendo_cli.phantom.setup import default_setup
from ctendo_cli.vision.config import load_detect_config
from ctendo_cli.vision.detector import TipDetector


def _frames(distal_end: str, n: int = 6):
    """``n`` frames of random scope shapes over a smooth background, ends of ``distal_end``."""
    setup = default_setup()
    h, w = setup.carm.height_px, setup.carm.width_px
    yy, xx = np.mgrid[0:h, 0:w]
    drr = (2.0 + 0.5 * np.sin(xx / 60.0) * np.cos(yy / 45.0)).astype(np.float32)
    sim = xray.XraySimulator.from_drr(drr, setup)
    sim.distal_end = distal_end
    rng = np.random.default_rng(3)
    out = []
    while len(out) < n:
        cl = frames.apply(setup.base_from_phantom, xray.random_centerline_phantom(rng))
        fr = sim.render(cl, 1.5, rng, randomize=False)
        if fr.tip_visible:
            out.append((fr, sim.project_base(cl[-4:])[0]))
    return out


def _reach_past_tip_px(fr, uv_tail) -> float:
    """How far the scope's mask reaches past the tip along the projected axis, px."""
    axis = uv_tail[-1] - uv_tail[-2]
    axis /= np.linalg.norm(axis)
    vv, uu = np.nonzero(fr.mask)
    rel = np.column_stack([uu, vv]) - fr.tip_uv
    near = np.abs(rel @ np.array([-axis[1], axis[0]])) < 1.0   # on the axis
    return float(np.max(rel[near] @ axis))


def test_the_renderer_draws_a_cap_or_a_flat_face():
    r_px = 1.5 / default_setup().carm.pixel_mm_at_iso
    for fr, tail in _frames("hemisphere", 3):
        assert _reach_past_tip_px(fr, tail) > 0.6 * r_px          # the cap reaches about r past it
    for fr, tail in _frames("flat", 3):
        assert _reach_past_tip_px(fr, tail) <= 1.0                 # the face is at the tip


@pytest.mark.parametrize("distal_end", ["hemisphere", "flat"])
def test_the_detector_follows_the_setting(distal_end):
    right = TipDetector("classic", config=load_detect_config({"distal_end": distal_end}))
    other = "flat" if distal_end == "hemisphere" else "hemisphere"
    wrong = TipDetector("classic", config=load_detect_config({"distal_end": other}))
    err_right, err_wrong = [], []
    for fr, _ in _frames(distal_end):
        a, b = right.detect(fr.image), wrong.detect(fr.image)
        assert a.found and b.found
        err_right.append(np.linalg.norm(a.uv - fr.tip_uv))
        err_wrong.append(np.linalg.norm(b.uv - fr.tip_uv))
    assert np.median(err_right) < 1.0, err_right
    assert np.median(err_wrong) > 2.0, err_wrong        # a wrong setting costs about a radius


def test_the_shipped_refiner_is_not_used_on_flat_ends():
    from ctendo_cli.vision.detector import SEGMENTERS

    assert SEGMENTERS["learned"](load_detect_config({"distal_end": "hemisphere"})).refiner is not None
    assert SEGMENTERS["learned"](load_detect_config({"distal_end": "flat"})).refiner is None


def test_distal_end_is_checked():
    assert load_endoscope_config().distal_end == "hemisphere"
    with pytest.raises(CtendoError, match="distal_end"):
        load_endoscope_config(overrides={"distal_end": "round"})
