"""The tube path behind a tip (vision/tube_path.py) and the logistic fit of the heat-map
calibration that weighs its measures (vision/heatmap_calibrate.fit_logistic)."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.vision.config import load_detect_config
from ctendo_cli.vision.preprocess import smooth_frame
from ctendo_cli.vision.tube_path import (
    FEATURES, border_path, feature_vector, logistic, path_features, tube_map)

W_PX = 7.0  # the 3 mm scope at 0.42 mm/px


def _frame(rng, *, tube_width=W_PX, end_u=300.0, v=200.0, blob=None, depth=0.3, shape=(400, 480), noise=0.01):
    """A noisy bright frame with a horizontal dark tube from the left border to ``end_u`` (and
    an isolated dark disc at ``blob`` (u, v)), normalised-looking: scope dark."""
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    r = tube_width / 2
    d = np.where(xx <= end_u, np.abs(yy - v), np.hypot(xx - end_u, yy - v))
    thick = np.sqrt(np.clip(1 - (d / r) ** 2, 0, None)) if tube_width > 0 else 0 * xx
    img = 0.8 - depth * thick
    if blob is not None:
        img -= depth * (np.hypot(xx - blob[0], yy - blob[1]) < 1.5 * r)
    return np.clip(img + rng.normal(0, noise, shape), 0, 1).astype(np.float32)


def test_the_tube_is_believed_and_a_thin_wire_is_not():
    rng = np.random.default_rng(0)
    t = tube_map(_frame(rng), W_PX)
    assert t.belief.shape == (229, 274)                              # 4 px per scope width
    row = int(round(t.to_grid([0.0, 200.0])[1]))
    assert np.median(t.belief[row, 10:160]) > 0.9                    # along the tube
    assert np.median(t.belief[row + 20, 10:160]) < 0.05              # beside it
    # a 2 px line of the tube's depth responds at ~1/8 of its strength: in noise where the
    # tube is still sure, the line is not
    tube = tube_map(_frame(rng, noise=0.03), W_PX)
    wire = tube_map(_frame(rng, tube_width=2.0, noise=0.03), W_PX)
    assert np.median(tube.belief[row, 10:160]) > 0.9 and np.median(wire.belief[row, 10:160]) < 0.3


def test_path_from_a_real_tip_runs_along_the_tube_to_the_border():
    rng = np.random.default_rng(1)
    img = _frame(rng)
    path, belief = border_path(tube_map(img, W_PX), np.array([300.0, 200.0]))
    assert path[0, 0] < 2.0 and abs(path[0, 1] - 200) < 3               # entry at the left border
    assert np.linalg.norm(path[-1] - [300, 200]) < 2.0                   # ends at the tip
    assert np.max(np.abs(path[:, 1] - 200)) < 3.0                        # along the tube
    f = path_features(smooth_frame(img), path, belief, load_detect_config())
    assert set(f) == set(FEATURES)
    assert f["gap"] < 0.5 and f["max_gap"] < 0.5 and f["length"] == 1.0   # 300 px = 43 widths, capped at 20
    assert f["shaft_bend"] < 0.3 and f["backtrack"] < 0.3 and f["imbalance"] < 0.3 and f["width_error"] < 0.3
    assert f["mask_cover"] == 0.0                                         # no mask given


def test_an_isolated_blob_has_a_long_gap_behind_it():
    rng = np.random.default_rng(2)
    img = _frame(rng, tube_width=0.0, blob=(240.0, 200.0))
    path, belief = border_path(tube_map(img, W_PX), np.array([240.0, 200.0]))
    f = path_features(smooth_frame(img), path, belief, load_detect_config())
    assert f["max_gap"] > 15.0                                            # ~190 px to the nearest border
    mask = np.zeros((200, 240), bool)
    mask[95:105, 100:125] = True                                          # at 2 px per mask px: around the blob
    f2 = path_features(smooth_frame(img), path, belief, load_detect_config(), mask=mask, mask_px=2.0)
    assert 0.0 < f2["mask_cover"] < 0.2 and f2["mask_cover_end"] > f2["mask_cover"]


def test_the_window_bounds_the_map_and_its_edge_is_an_exit():
    rng = np.random.default_rng(5)
    img = _frame(rng)
    t = tube_map(img, W_PX, np.array([300.0, 200.0]))
    assert max(t.belief.shape) <= 2 * 24 * 4 + 2                         # WINDOW_WIDTHS either side, 4 px per width
    assert np.allclose(t.to_frame(t.to_grid([[123.0, 201.0]])), [[123.0, 201.0]])
    path, _ = border_path(t, np.array([300.0, 200.0]))
    assert abs(path[0, 0] - (300 - 24 * W_PX)) < 2.0 and abs(path[0, 1] - 200) < 3   # the window's edge, on the tube
    assert np.linalg.norm(path[-1] - [300, 200]) < 2.0


def test_a_tip_on_the_border_has_a_one_point_path():
    rng = np.random.default_rng(3)
    img = _frame(rng)
    path, belief = border_path(tube_map(img, W_PX), np.array([0.0, 200.0]))
    f = path_features(smooth_frame(img), path, belief, load_detect_config())
    assert len(path) >= 1 and f["length"] < 0.05 and np.all(np.isfinite(list(f.values())))


def test_feature_vector_and_logistic():
    f = dict.fromkeys(FEATURES, 0.0)
    x = feature_vector(0.5, f)
    assert x.shape == (1 + len(FEATURES),) and np.allclose(x, 0.0)
    assert np.isfinite(feature_vector(1.0, f)[0]) and np.isfinite(feature_vector(0.0, f)[0])
    w = np.zeros(len(FEATURES) + 2)
    assert logistic(w, x) == 0.5
    w[0], w[-1] = 1.0, -1e4                                             # no overflow
    assert logistic(w, x) == 0.0 and logistic(-w, x) == 1.0


def test_fit_logistic_recovers_known_weights():
    from ctendo_cli.vision.heatmap_calibrate import fit_logistic

    rng = np.random.default_rng(4)
    x = rng.normal(0, 1, (4000, 3))
    w_true = np.array([2.0, -1.0, 0.0, 0.5])
    p = 1 / (1 + np.exp(-(x @ w_true[:3] + w_true[3])))
    w = fit_logistic(x, rng.uniform(0, 1, 4000) < p, l2=0.0)
    assert np.allclose(w, w_true, atol=0.15)
    # a separable set stays finite under the penalty
    w_sep = fit_logistic(x[:, :1], x[:, 0] > 0)
    assert np.all(np.isfinite(w_sep)) and w_sep[0] > 1.0


def test_a_path_model_over_other_features_is_refused(tmp_path):
    import torch

    from ctendo_cli.errors import CtendoError
    from ctendo_cli.vision.heatmap import DEFAULT_HEATMAP_WEIGHTS, HeatmapLocator

    ck = torch.load(DEFAULT_HEATMAP_WEIGHTS, map_location="cpu", weights_only=True)
    assert HeatmapLocator.load().path_model is not None                 # the shipped weights have one
    ck["calibration"]["path_model"] = {"features": ["gap"], "weights": [0.0, 0.0, 0.0]}
    torch.save(ck, tmp_path / "old.pt")
    with pytest.raises(CtendoError, match="recalibrate"):
        HeatmapLocator.load(tmp_path / "old.pt")
    stale = HeatmapLocator.load(tmp_path / "old.pt", calibrated=False)  # what calibrate-tip-heatmap loads
    assert stale.path_model is None and stale.calibration is None
    ck["calibration"]["path_model"] = {"features": list(FEATURES), "weights": [float("nan")] * (len(FEATURES) + 2)}
    torch.save(ck, tmp_path / "nan.pt")
    with pytest.raises(CtendoError, match="not finite"):
        HeatmapLocator.load(tmp_path / "nan.pt")


def test_a_frame_without_a_scope_says_what_the_tube_looked_like():
    from ctendo_cli.vision.detector import detect_tip

    rng = np.random.default_rng(6)
    img = _frame(rng, tube_width=0.0, blob=(128.0, 100.0), shape=(256, 256))
    d = detect_tip(img, method="heatmap")
    assert not d.found and "tube behind it" in d.reason and "below heatmap_min_confidence" in d.reason


def test_the_path_is_the_cheapest_way_out_of_the_window():
    """The search from the tip stops at the first way out: its path must cost what a full
    search from outside the window says the cheapest exit costs (MCP_Geometric's metric: a step
    costs its length times the mean of its two pixels' costs, the step out of the window half
    the edge pixel's)."""
    from skimage.graph import MCP_Geometric

    from ctendo_cli.vision.tube_path import ON_COST, TubeMap

    rng = np.random.default_rng(7)
    h, w = 60, 80
    for _ in range(5):
        belief = np.clip(rng.random((h, w)) ** 3 * 1.5, 0, 1).astype(np.float32)
        tip = rng.uniform([10, 10], [w - 10, h - 10])
        path, b = border_path(TubeMap(belief, np.ones(2), np.zeros(2)), tip)
        cost = ON_COST + 1.0 - belief.astype(float)
        rc = np.round(path[:, ::-1]).astype(int)
        steps = np.diff(rc, axis=0)
        assert np.all(np.abs(steps) <= 1) and np.all(np.abs(steps).sum(axis=1) > 0)   # 8-connected
        assert np.allclose(b, belief[rc[:, 0], rc[:, 1]])
        assert np.array_equal(rc[-1], np.round(tip[::-1]))                          # ends at the tip
        r0, c0 = rc[0]
        assert r0 in (0, h - 1) or c0 in (0, w - 1)                                  # enters at the edge
        c_path = 0.5 * cost[r0, c0] + np.sum(
            0.5 * (cost[rc[:-1, 0], rc[:-1, 1]] + cost[rc[1:, 0], rc[1:, 1]]) * np.hypot(*steps.T))
        # Every pixel's cheapest way out: a search over the whole window from a free ring round it.
        ringed = np.zeros((h + 2, w + 2))
        ringed[1:-1, 1:-1] = cost
        cum, _ = MCP_Geometric(ringed).find_costs([(0, 0)])
        assert c_path == pytest.approx(cum[rc[-1, 0] + 1, rc[-1, 1] + 1], rel=1e-9)
