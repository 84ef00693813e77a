"""Tip detection: accuracy on simulated frames, no-scope frames, bad input, tracking, plug-ins."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.vision import (
    candidates, classic, config, detector, numeric, preprocess, refine, ridge_path, scope_end, skeleton, tracking,
    verify)
from ctendo_cli.vision.types import TipDetection
from tests.vision.conftest import scope_frames


def _errors(sim, method: str, n: int, seed: int, occlusion: bool = False):
    errs = []
    for fr, _ in scope_frames(sim, n, seed, occlusion=occlusion):
        d = detector.detect_tip(fr.image, method=method)
        errs.append(np.linalg.norm(d.uv - fr.tip_uv) if d.found else np.inf)
    return np.array(errs)


def test_classic_finds_the_tip_sub_pixel(sim):
    errs = _errors(sim, "classic", 16, seed=11)
    assert np.mean(errs <= 3.0) >= 0.85
    assert np.median(errs) < 0.8


def test_classic_with_occluders(sim):
    errs = _errors(sim, "classic", 12, seed=12, occlusion=True)
    assert np.mean(errs <= 3.0) >= 0.75


def test_no_scope_frames_are_not_found(sim):
    rng = np.random.default_rng(13)
    found = [detector.detect_tip(sim.render(None, 1.5, rng, scope=False).image).found for _ in range(10)]
    assert sum(found) == 0


def test_learned_shipped_weights(sim):
    errs = _errors(sim, "learned", 8, seed=14)
    assert np.mean(errs <= 3.0) >= 0.75
    assert np.median(errs) < 1.0


@pytest.mark.parametrize("bad, msg", [
    (np.zeros((512, 512)), "empty"),
    (np.ones((4, 64, 64)), "2-D"),
    (np.full((64, 64), np.nan), "NaN"),
    (np.ones((8, 8)), "too small"),
])
def test_bad_images_raise(bad, msg):
    with pytest.raises(CtendoError, match=msg):
        detector.detect_tip(bad)


def test_tracker_predicts_hidden_tips_and_gates_jumps():
    tr = tracking.TipTracker(accel_px_s2=50.0, meas_px=0.5)
    rng = np.random.default_rng(0)
    v = np.array([30.0, -12.0])  # px/s
    for k in range(30):
        t = k / 15
        truth = np.array([100.0, 200.0]) + v * t
        det = TipDetection(True, truth + rng.normal(0, 0.3, 2), 1.0, 0.0)
        if 15 <= k < 20:
            det = None  # tip hidden: predicted from the velocity
        if k == 25:
            det = TipDetection(True, truth + [40.0, 0.0], 1.0, 0.0)  # a false detection
        out = tr.update(det, t)
        if 15 <= k < 20:
            assert out.predicted and np.linalg.norm(out.uv - truth) < 1.5
        if k == 25:
            assert out.gated and out.predicted and np.linalg.norm(out.uv - truth) < 1.5
    assert np.allclose(out.velocity_px_s, v, atol=6.0)


def test_tracker_reacquires_after_a_real_jump():
    tr = tracking.TipTracker(accel_px_s2=50.0, meas_px=0.5, reacquire=3)
    for k in range(10):
        tr.update(TipDetection(True, np.array([50.0, 50.0]), 1.0, 0.0), k / 15)
    outs = [tr.update(TipDetection(True, np.array([150.0, 80.0]), 1.0, 0.0), (10 + k) / 15)
            for k in range(4)]
    assert outs[0].gated and outs[1].gated
    assert np.allclose(outs[-1].uv, [150.0, 80.0], atol=1.0)


def test_plugin_segmenter_protocol(sim, tmp_path, monkeypatch):
    import torch

    conv = torch.nn.Conv2d(1, 1, 5, padding=2)
    with torch.no_grad():
        k = torch.full((5, 5), 1.0 / 20)
        k[:, 2] = k[2, :] = 0.0
        k[2, 2] = -1.0 + 0.0
        conv.weight[:] = (k - k.mean())[None, None]
        conv.bias.zero_()
    w = tmp_path / "stand_in.pt"
    torch.save(conv.state_dict(), w)
    cfg = config.load_detect_config({"method": "plugin", "plugin": "tests.vision.stand_in_segmenter:StandInSegmenter",
                                     "plugin_weights": str(w)})
    det = detector.TipDetector("plugin", config=cfg)
    assert det.method == "stand-in"
    fr, _ = scope_frames(sim, 1, seed=15)[0]
    out = det.detect(fr.image)
    assert out.found and np.linalg.norm(out.uv - fr.tip_uv) < 3.0
    bad = config.load_detect_config({"method": "plugin", "plugin": "no_such_module:X"})
    with pytest.raises(CtendoError, match="cannot import"):
        detector.TipDetector("plugin", config=bad)


def test_end_edge_ignores_a_wall_past_the_tip_and_a_black_clipped_shaft():
    """The edge stays on the end cap when a dark band crosses the axis beyond it."""
    ta = np.arange(-13.0, 22.0, 0.25)
    side = np.full_like(ta, 0.5)
    centre = np.clip((ta - 0.0) / 4.0, 0.0, 1.0) * 0.5  # clipped black shaft, cap from 0 to 4 px
    wall = (ta > 6.0) & (ta < 14.0)  # a wall crossing the axis: centre and sides darken alike
    side[wall] -= 0.3
    centre[wall] -= 0.3
    shaft = (ta >= -13.0) & (ta <= -3.0)
    t_edge, d_in, f_out = refine._end_edge(ta, centre, side, shaft, 3.57)
    assert abs(t_edge - 4.0 * refine.EDGE_LEVEL) < 0.2 and d_in == pytest.approx(0.5) and f_out > 0.9


def test_end_edge_ignores_a_shaft_turning_lighter_over_a_brighter_background():
    """A shaft running onto a brighter background turns lighter, as dark against its sides as
    before: the edge is the end cap's (0 to 4 px), not on the shaft."""
    ta = np.arange(-13.0, 22.0, 0.25)
    side = 0.4 + 0.4 * np.clip((ta + 10.0) / 8.0, 0.0, 1.0)  # 0.4 -> 0.8 from -10 to -2 px
    centre = np.where(ta < 0.0, side - 0.3, side - 0.3 * (1.0 - np.clip(ta / 4.0, 0.0, 1.0)))
    shaft = (ta >= -13.0) & (ta <= -3.0)
    t_edge, _, f_out = refine._end_edge(ta, centre, side, shaft, 3.57)
    assert abs(t_edge - 4.0 * refine.EDGE_LEVEL) < 0.3 and f_out > 0.9


def test_end_edge_level_is_relative_to_a_fainter_continuation():
    """A fainter line continuing the scope: the level is a fraction of the way to it, not to the
    background."""
    ta = np.arange(-13.0, 22.0, 0.25)
    side = np.full_like(ta, 0.6)
    centre = 0.1 + np.clip(ta / 4.0, 0.0, 1.0) * 0.3  # shaft 0.1, a fainter line at 0.4 past the end
    t_edge, _, f_out = refine._end_edge(ta, centre, side, (ta <= -3.0), 3.57)
    # EDGE_LEVEL of the 0 -> 0.6 rise (1.2 px), not of the way to the background (2 px).
    assert f_out == pytest.approx(0.6, abs=0.02) and abs(t_edge - 4.0 * refine.EDGE_LEVEL) < 0.2


def test_entry_from_saturated_air():
    """Clipped white counts as the field's edge for pieces that miss the image border."""
    small = np.full((64, 64), 0.5, dtype=np.float32)
    small[:, :20] = 1.0  # air clipped to white on the left
    border, sat = candidates._border_distance(small.shape), candidates._saturation_distance(small)
    assert border[32, 32] == 31.0 and border[0, 5] == 0.0 and border[63, 40] == 0.0
    assert sat[32, 21] <= 2.0 and sat[32, 40] == pytest.approx(20.0, abs=1.5)


def test_entries_spread_over_the_border():
    """Entry candidates: least cost first, then distinct pixels within the slack."""
    us = np.array([0, 1, 50, 51, 30])
    vs = np.array([10, 11, 40, 41, 30])
    cost = np.array([0.0, 1.0, 1.0, 0.5, 20.0])
    assert skeleton._entries(cost, us, vs, max_n=3) == [0, 3]


def _band_frame(left: float, right: float, width: int, *, n: int = 512, end_v: int = 300,
                seed: int = 0) -> np.ndarray:
    """(n, n) frame: a dark (0.3) vertical band ``width`` px wide from the top border to row
    ``end_v``, centred on column n / 2, between backgrounds ``left`` and ``right``; blur, noise."""
    import cv2

    img = np.full((n, n), left, np.float32)
    img[:, n // 2:] = right
    img[:end_v, n // 2 - width // 2: n // 2 - width // 2 + width] = 0.3
    noise = np.random.default_rng(seed).normal(0.0, 0.01, (n, n)).astype(np.float32)
    return cv2.GaussianBlur(img, (0, 0), 1.0) + noise


def test_dark_rim_of_a_bright_structure_is_not_the_scope():
    """A no-scope frame's dark edge line (bright bone on one side) passes the skeleton method's
    local tip checks but not the whole-path test, and the classic method's two-sided ridge
    filter does not see it; the same band between equal backgrounds both find."""
    rim = _band_frame(0.45, 0.9, 7)
    d = detector.TipDetector("skeleton").detect(rim)
    assert not d.found and "one-sided" in d.reason
    off = config.load_detect_config({"min_side_balance": 0.0, "min_path_width_ratio": 0.0})
    assert detector.TipDetector("skeleton", config=off).detect(rim).found  # the path test rejects it
    assert not detector.TipDetector("classic").detect(rim).found
    for method in ("skeleton", "classic"):
        tube = detector.TipDetector(method).detect(_band_frame(0.45, 0.45, 7))
        assert tube.found and abs(tube.uv[0] - 256.0) < 0.5 and 292.0 < tube.uv[1] < 300.0, method


def test_path_verification_measures_balance_and_width():
    """verify_scope_path on straight paths: a 7 px tube passes, a rim and a 3 px wire fail."""
    import cv2

    cfg = config.load_detect_config()
    path = np.column_stack([np.full(60, 256.0), np.linspace(0.0, 290.0, 60)])
    for left, right, width, expect in [(0.45, 0.45, 7, ""), (0.45, 0.9, 7, "one-sided"),
                                       (0.45, 0.45, 3, "thinner")]:
        sm = cv2.GaussianBlur(_band_frame(left, right, width), (0, 0), 1.5)
        reason = verify.verify_scope_path(sm, path, cfg)
        assert (reason == "") if expect == "" else (expect in reason), (width, reason)
    # Too short a path to judge: left to the tip's checks.
    assert verify.verify_scope_path(sm, path[:3] * [1.0, 0.05], cfg) == ""


def test_bfs_matches_scipy_shortest_path():
    """The skeleton's breadth-first search gives scipy's unweighted geodesic distances."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path

    comp = np.zeros((40, 60), dtype=bool)
    comp[18:22, 2:58] = True
    comp[5:22, 30:33] = True  # a side branch: a T-shaped skeleton
    vs, us, deg, nbs = skeleton._skeleton_graph(comp)
    rows = [i for i, js in enumerate(nbs) for _ in js]
    cols = [j for js in nbs for j in js]
    g = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(vs), len(vs))).tocsr()
    ref = shortest_path(g, unweighted=True, indices=0)
    dist, par = skeleton._bfs(nbs, 0)
    assert np.array_equal(np.where(np.isfinite(ref), ref, -1.0), dist)
    assert par[0] == -1 and all(dist[par[i]] == dist[i] - 1 for i in range(1, len(vs)) if dist[i] > 0)
    assert np.array_equal(deg, [len(js) for js in nbs])


def test_paths_to_other_ends_share_the_main_paths_prefix():
    """Every path from the entry is the parent chain to its end (the shared shaft is not walked
    again, but each path holds it)."""
    comp = np.zeros((60, 90), dtype=bool)
    comp[28:32, 2:88] = True
    comp[5:32, 40:43] = True  # two side branches off the shaft
    comp[28:55, 65:68] = True
    vs, us, deg, nbs = skeleton._skeleton_graph(comp)
    entry = int(np.argmin(us))
    dark = np.zeros(comp.shape)
    paths = skeleton._paths_from(entry, vs, us, deg, nbs, 6, dark)
    _, par = skeleton._bfs(nbs, entry)
    ends = np.flatnonzero(deg <= 1)
    assert len(paths) == len(ends) - 1  # every end but the entry
    for p in paths:
        end = int(np.flatnonzero((us == p[-1, 0]) & (vs == p[-1, 1]))[0])
        chain = [end]
        while par[chain[-1]] >= 0:
            chain.append(int(par[chain[-1]]))
        assert np.array_equal(p, np.column_stack([us, vs])[chain[::-1]].astype(float))


def test_sampling_and_axis_fit_match_their_reference_formulas():
    """Bilinear samples (OpenCV's remap) match the textbook formula, edge-clamped; the axis fit
    matches ``np.polyfit``."""
    rng = np.random.default_rng(0)
    img = rng.random((40, 50)).astype(np.float32)
    u, v = rng.uniform(-3, 52, (7, 9)), rng.uniform(-3, 42, (7, 9))
    uc, vc = np.clip(u, 0, 49 - 1e-9), np.clip(v, 0, 39 - 1e-9)
    u0, v0 = np.floor(uc).astype(int), np.floor(vc).astype(int)
    u1, v1 = np.minimum(u0 + 1, 49), np.minimum(v0 + 1, 39)
    fu, fv = uc - u0, vc - v0
    ref = ((img[v0, u0] * (1 - fu) + img[v0, u1] * fu) * (1 - fv)
           + (img[v1, u0] * (1 - fu) + img[v1, u1] * fu) * fv)
    got = numeric._bilinear(img, u, v)
    assert got.shape == u.shape and got.dtype == np.float64
    assert np.abs(got - ref).max() < 5e-5
    assert numeric._bilinear(img, u[0], v[0]).shape == (9,)
    assert numeric._bilinear(img, np.zeros((0, 9)), np.zeros((0, 9))).shape == (0, 9)
    t = np.array([-13.0, -10.5, -8.0, -5.5, -3.0])
    y = 0.02 * t ** 2 - 0.3 * t + 1.0 + rng.normal(0, 0.05, 5)
    for deg in (1, 2):
        assert np.allclose(refine._polyfit(t, y, deg), np.polyfit(t, y, deg), atol=1e-9)


def test_saturation_distance_in_a_box_matches_the_whole_frame():
    """The box-limited distance equals the whole frame's within its margin."""
    small = np.full((64, 64), 0.5, dtype=np.float32)
    small[:, :20] = 1.0
    whole = candidates._saturation_distance(small)
    box = candidates._saturation_distance(small, (24, 30, 10, 12), margin=8)
    ref = whole[30:42, 24:34]
    assert box.shape == ref.shape and np.allclose(box[ref <= 8], ref[ref <= 8])
    far = candidates._saturation_distance(small, (44, 30, 10, 12), margin=8)
    assert far.min() > 2.0  # no white within the margin: not an entry


def test_reused_buffers_do_not_leak_between_frames_and_crops():
    """The detector's work arrays are reused; alternating frame sizes gives the same results."""
    det = detector.TipDetector("classic")
    tube = _band_frame(0.45, 0.45, 7)
    first = det.detect(tube)
    crop = det.detect(np.ascontiguousarray(tube[160:416, 128:384]))
    det.detect(_band_frame(0.45, 0.9, 7, seed=1))  # another frame of the same size in between
    again = det.detect(tube)
    assert first.found and again.found and np.allclose(first.uv, again.uv)
    assert crop.found and np.allclose(crop.uv + [128, 160], first.uv, atol=0.3)


@pytest.mark.parametrize("crossing", [0.5, 0.75])
def test_a_bright_structure_under_the_shaft_is_not_its_end(monkeypatch, crossing):
    """The shaft crossing a bright strip is fainter there (bad for the end cut) but returns to
    its level past it: the tip is found at the band's end, not at the strip. Also where the
    crossing keeps only ~40 % of the shaft's darkness against its sides (0.75: 0.15 against
    0.4; a shaft crossing a rim's bright side obliquely)."""
    import cv2

    img = np.full((512, 512), 0.45, np.float32)
    img[150:162, :] = 0.9  # a bright structure across the shaft
    img[:300, 253:260] = 0.05  # the scope, clipped dark
    img[150:162, 253:260] = crossing  # fainter where it crosses the bright strip
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0.0, 0.01, img.shape).astype(np.float32)
    cfg = config.load_detect_config()
    sm = preprocess.smooth_frame(img)
    path = np.column_stack([np.full(140, 256.0), np.linspace(0.0, 278.0, 140)])
    end = scope_end.find_scope_end(img, path, cfg, smoothed=sm)[-1]
    assert end[1] > 280.0  # kept (and extended) past the strip
    monkeypatch.setattr(scope_end, "RETURN_WITHIN_PX", 0.0)  # no look-ahead: cut at the strip
    assert scope_end.find_scope_end(img, path, cfg, smoothed=sm)[-1][1] < 152.0


def test_a_scope_leaving_a_rim_it_ran_along_is_followed_past_the_exit(monkeypatch):
    """Over a rim the shaft is darker (both attenuate); where it leaves the rim it is as dark
    as elsewhere but lighter than just before, like a fainter line continuing it: the first
    cut stops at the exit, the rim-exit cut runs on to the tip, and the detector takes it."""
    import cv2

    img = np.full((512, 512), 0.6, np.float32)
    img[:300, 253:260] = 0.3  # the scope, 0.3 darker than its sides
    img[150:220, 251:263] -= 0.2  # a rim it runs along for 70 px
    rng = np.random.default_rng(2)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0.0, 0.01, img.shape).astype(np.float32)
    cfg = config.load_detect_config()
    sm = preprocess.smooth_frame(img)
    path = np.column_stack([np.full(150, 256.0), np.linspace(0.0, 298.0, 150)])
    first, past_rim = scope_end.scope_end_cuts(img, path, cfg, smoothed=sm, rim_exit=True)
    assert 210.0 < first[-1][1] < 232.0  # the rim's exit
    assert past_rim is not None and past_rim[-1][1] > 290.0
    assert scope_end.find_scope_end(img, path, cfg, smoothed=sm)[-1][1] == first[-1][1]
    det = detector.TipDetector("skeleton")
    det._smoothed, det._verified = None, (None, "")
    cand = candidates._Candidate(0, True, 298.0, 1.0, path, [])
    chosen, _ = next(det._scope_paths(preprocess.normalise_image(img), cand))
    assert chosen[-1][1] > 290.0
    # Where the path does not regain the shaft's darkness past the exit, the cut stays.
    monkeypatch.setattr(scope_end, "RIM_EXIT_DARK", 1.5)
    assert scope_end.scope_end_cuts(img, path, cfg, smoothed=sm, rim_exit=True)[1] is None


def test_a_fainter_line_after_the_end_is_still_cut():
    """A fainter line continuing the scope never returns to the shaft's level: the cut stays."""
    img = _band_frame(0.45, 0.45, 7, end_v=200)
    img[200:300, 253:260] += 0.12  # fainter continuation (0.42 against the shaft's 0.3)
    cfg = config.load_detect_config()
    path = np.column_stack([np.full(140, 256.0), np.linspace(0.0, 290.0, 140)])
    end = scope_end.find_scope_end(img, path, cfg, smoothed=preprocess.smooth_frame(img))[-1]
    assert 190.0 < end[1] < 206.0


def test_rigid_shaft_prior_ignores_the_skeletons_border_hook():
    """A straight shaft whose skeleton hooks at the border or jogs at a crossing passes; a
    skull-like arc does not."""
    cfg = config.load_detect_config()
    s = np.arange(2.0, 140.0, 2.0)
    shaft = np.vstack([[[0.0, 234.0], [0.0, 236.0]], np.column_stack([s, 238.0 + 0.18 * s])])
    assert verify._straight_start(shaft, cfg, scale=2.0)
    a = np.linspace(0.0, 1.2, 80)
    arc = np.column_stack([200.0 * np.sin(a), 200.0 * (1.0 - np.cos(a))])
    assert not verify._straight_start(arc, cfg, scale=2.0)
    # A wire crossing the shaft jogs its skeleton for two points: still straight; a longer
    # excursion is not.
    jog = shaft.copy()
    jog[20:22, 1] += 5.0
    assert verify._straight_start(jog, cfg, scale=2.0)
    jog[20:26, 1] += 5.0
    assert not verify._straight_start(jog, cfg, scale=2.0)


def test_scope_path_prefers_a_path_that_passes_verification(monkeypatch):
    """Of a candidate's paths, the longest is a one-sided rim: the tube path is chosen."""
    img = _band_frame(0.45, 0.45, 7, end_v=300)
    img[:, 380:] = 0.9  # bright structure on the right ...
    img[:450, 373:380] = 0.3  # ... with a dark rim: a longer, one-sided line
    tube = np.column_stack([np.full(100, 256.0), np.linspace(0.0, 296.0, 100)])
    rim = np.column_stack([np.full(150, 376.0), np.linspace(0.0, 446.0, 150)])
    det = detector.TipDetector("skeleton")
    det._smoothed, det._verified = None, (None, "")
    cand = candidates._Candidate(0, True, 446.0, 1.0, rim, [tube])
    chosen, skeleton_path = next(det._scope_paths(preprocess.normalise_image(img), cand))
    assert abs(chosen[-1][0] - 256.0) < 2.0 and 285.0 < chosen[-1][1] < 305.0
    assert skeleton_path is tube  # with the skeleton path it was cut from
    monkeypatch.setattr(detector, "verify_scope_path", lambda *a: "")  # length alone: the rim
    det._smoothed = None
    assert abs(next(det._scope_paths(preprocess.normalise_image(img), cand))[0][-1][0] - 376.0) < 3.0


def test_smoothing_around_the_paths_equals_the_whole_frames():
    """The blur made only around a candidate's paths has the whole frame's values there, and
    the extension stays inside the region it returns."""
    img = preprocess.normalise_image(_band_frame(0.45, 0.45, 7))
    det = detector.TipDetector("skeleton")
    det._smoothed = None
    paths = [np.column_stack([np.full(50, 256.0), np.linspace(0.0, 150.0, 50)])]
    u0, v0, u1, v1 = det._smooth_around(img, paths)
    full = preprocess.smooth_frame(img)
    assert (u0, v0) == (256 - 88, 0) and v1 == 150 + 89
    assert np.array_equal(det._smoothed[v0:v1, u0:u1], full[v0:v1, u0:u1])
    cfg = config.load_detect_config()
    end = scope_end.find_scope_end(img, paths[0], cfg, smoothed=det._smoothed, extend_box=(u0, v0, u1, v1))[-1]
    assert 150.0 < end[1] <= v1 - 1 - scope_end.SAMPLE_REACH_PX


def test_path_verification_rejects_a_path_ending_on_a_rim():
    """A path on the tube that ends along a rim (bright on one side) for its last 60 px fails
    the end-stretch test though its whole-path balance is the tube's."""
    cfg = config.load_detect_config()
    path = np.column_stack([np.full(100, 256.0), np.linspace(0.0, 296.0, 100)])
    tube = _band_frame(0.45, 0.45, 7)
    rim = tube.copy()
    rim[236:300, 261:] = 0.9  # a bright structure on one side of the last 60 px ...
    rim[236:300, :252] = 0.33  # ... and the other side nearly as dark as the line
    for img, expect in [(tube, ""), (rim, "at the path's end")]:
        reason = verify.verify_scope_path(preprocess.smooth_frame(img), path, cfg)
        assert (reason == "") if expect == "" else (expect in reason), reason
    # Without the end-stretch test (a tip the refiner is sure of, beside a dark wall) it passes.
    assert verify.verify_scope_path(preprocess.smooth_frame(rim), path, cfg, end_balance=False) == ""


def _bent_path(straight_px: float, bend_px: float, after_px: float, *, turn_rad: float = 1.4
               ) -> np.ndarray:
    """(M, 2) path every ~1 px: ``straight_px`` down column 256, an arc of ``bend_px`` turning
    ``turn_rad``, then ``after_px`` straight on."""
    pts = [np.column_stack([np.full(int(straight_px), 256.0), np.arange(int(straight_px), dtype=float)])]
    p, ang = pts[0][-1], np.pi / 2
    out = []
    for s in range(int(bend_px) + int(after_px)):
        ang += turn_rad / bend_px if s < bend_px else 0.0
        p = p + [np.cos(ang), np.sin(ang)]
        out.append(p)
    return np.vstack([pts[0], np.array(out)])


def test_shaft_prior_lets_only_the_bending_part_bend():
    """A scope bends only in its distal bending_length_mm (67 px here): a path bending within
    that of its end passes, one that bends 100 px before its end (a rim followed from the
    scope) fails the path test."""
    cfg = config.load_detect_config()
    sm = preprocess.smooth_frame(_band_frame(0.45, 0.45, 7, end_v=512))
    scope = _bent_path(200, 50, 10)
    assert verify._shaft_deviation(scope, cfg) < 1.0
    onto_rim = _bent_path(200, 50, 100)
    assert verify._shaft_deviation(onto_rim, cfg) > cfg.shaft_tol_px
    assert "straight shaft" in verify.verify_scope_path(sm, onto_rim, cfg)
    # The same stretch of shaft without the rim: the prior does not reject it.
    assert "straight shaft" not in verify.verify_scope_path(sm, onto_rim[:260], cfg)


def test_shaft_prior_rejects_a_hairpin_back_along_the_shaft():
    """The bending part turns the tip at most ~130 deg, so its path runs back toward the entry a
    few px at most; a path that leaves the tip onto a rim and follows it back alongside the
    shaft (a 180 deg turn within the bending length) fails the path test."""
    cfg = config.load_detect_config()
    sm = preprocess.smooth_frame(_band_frame(0.45, 0.45, 7, end_v=512))
    limit_px = cfg.max_backtrack_mm / cfg.pixel_mm
    bend = _bent_path(200, 30, 15, turn_rad=np.deg2rad(130.0))
    assert verify._backtrack(bend, cfg) < limit_px
    assert "back toward" not in verify.verify_scope_path(sm, bend, cfg)
    hairpin = _bent_path(200, 20, 40, turn_rad=np.pi)
    assert verify._shaft_deviation(hairpin, cfg) < cfg.shaft_tol_px  # within the bending part
    assert verify._backtrack(hairpin, cfg) == pytest.approx(40.0 + 20.0 / np.pi, abs=2.0)  # the arc's radius, then 40 px back
    assert "back toward its entry" in verify.verify_scope_path(sm, hairpin, cfg)
    # A short path (a region of interest) takes the shaft's direction from its first 20 px.
    assert verify._backtrack(hairpin[150:], cfg) == pytest.approx(40.0 + 20.0 / np.pi, abs=2.0)


def test_bending_length_is_the_endoscopes():
    """detect.toml's bending part is endoscope.toml's flexible section plus wrist."""
    from ctendo_cli.kinematics.endoscope_config import load_endoscope_config

    e, cfg = load_endoscope_config(), config.load_detect_config()
    assert cfg.bending_length_mm == pytest.approx(e.flexible_length_mm + e.wrist_d_c_mm + e.wrist_d_f_mm)
    assert cfg.scope_radius_mm == pytest.approx(e.scope_radius_mm)


def test_end_edge_of_a_black_clipped_shaft_over_a_brightening_background():
    """A shaft clipped to black is darker against a brightening background only because the
    background brightens: for a clipped end the edge is the end cap's (darkness lost would put
    it 2 px further out); _clipped_before tells the clipped end from a dark unclipped one."""
    ta = np.arange(-13.0, 22.0, 0.25)
    side = 0.4 + 0.2 * np.clip((ta + 6.0) / 10.0, 0.0, 1.0)  # 0.4 -> 0.6 from -6 to 4 px
    centre = side * np.clip(ta / 4.0, 0.0, 1.0)  # black to the cap (0 to 4 px), then background
    shaft = (ta >= -13.0) & (ta <= -3.0)
    t_clip = refine._end_edge(ta, centre, side, shaft, 3.57, clipped=True)[0]
    t_dark = refine._end_edge(ta, centre, side, shaft, 3.57, clipped=False)[0]
    assert abs(t_clip - 4.0 * refine.EDGE_LEVEL) < 0.2 and t_dark > t_clip + 0.5
    patch = np.full((40, 40), 0.6, np.float32)
    patch[18:23, :20] = 0.0  # a black tube ending at u = 20
    tip, axis, nrm = np.array([20.0, 20.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0])
    assert refine._clipped_before(patch, tip, axis, nrm)
    patch[18:23, :20] = 0.05 + 0.01 * np.random.default_rng(0).standard_normal((5, 20))
    assert not refine._clipped_before(patch, tip, axis, nrm)


def test_route_through_a_loop_follows_the_dark_scope_not_a_brighter_shortcut():
    """A rim merged with the scope closes a loop in the skeleton: the fewest-pixel route to the
    end cuts across on the (brighter) rim, the darkest route stays on the scope."""
    comp = np.zeros((60, 80), bool)
    comp[10, 2:70] = True  # the scope: along row 10 ...
    comp[10:50, 69] = True  # ... then down to its end at row 49
    for k in range(30):  # a rim: a diagonal shortcut from (10, 30) ...
        comp[10 + k, 30 + k] = True
    comp[39, 59:70] = True  # ... that joins the scope at row 39
    dark = np.full(comp.shape, 0.6, np.float32)
    dark[10, :] = 0.05
    dark[:, 69] = 0.05
    cost = np.where(comp, np.arange(80)[None, :].astype(float), np.inf)  # entry: column 2
    path = skeleton._skeleton_branch(comp, cost, n_paths=2, dark=dark)[0]
    assert path[-1][1] >= 45  # the end at the bottom of the scope
    on_rim = [(u, v) for u, v in path if 32 <= u <= 66 and v > 12]
    assert not on_rim
    # Without grey levels the route is the fewest-pixel one, on the rim.
    path = skeleton._skeleton_branch(comp, cost, n_paths=1)
    assert any(32 <= u <= 66 and v > 12 for u, v in path)


def test_entry_from_white_air_needs_a_piece_that_leaves_the_white(monkeypatch):
    """The shaft hidden in white air shows from the skin line: that piece enters from the
    white. A dark blob lying in the white is no such entry (the shaft would show there too)."""
    img = np.full((512, 512), 1.0, np.float32)
    img[:, 256:] = 0.5  # the head from column 256; white (clipped) air left of it
    img[250:257, 256:420] = 0.1  # the scope, visible from the skin line
    img[96:104, 84:148] = 0.1  # a blob in the air
    mask = np.zeros((256, 256), bool)  # half resolution, each piece's mask to the white's edge
    mask[124:129, 126:210] = True
    mask[46:54, 40:76] = True
    cfg = config.load_detect_config()

    def ends():
        return [c.branch[-1] for c in candidates._candidates(mask, 2.0, img.shape, cfg, None, image=img)]

    assert any(abs(e[1] - 253.0) < 6.0 and e[0] > 400.0 for e in ends())
    assert not any(e[1] < 150.0 for e in ends())
    monkeypatch.setattr(candidates, "WHITE_REACH_PX", 0.0)  # without the test the blob enters
    assert any(e[1] < 150.0 for e in ends())


@pytest.mark.parametrize("method", ["skeleton", "classic"])
def test_a_whole_frame_needs_a_scope_path_of_min_whole_path_mm(method):
    """In a whole frame a 60 px line from the border (a blob's or a contour fragment's length)
    is not the scope; the same line in a 128 px region of interest (the bent end near the
    predicted tip) is."""
    det = detector.TipDetector(method)
    short = det.detect(_band_frame(0.45, 0.45, 7, end_v=60))
    assert not short.found and "min_whole_path_mm" in short.reason
    assert det.detect(_band_frame(0.45, 0.45, 7, end_v=300)).found
    roi = det.detect(_band_frame(0.45, 0.45, 7, n=128, end_v=60))
    assert roi.found and abs(roi.uv[1] - 56.5) < 1.5


def test_path_verification_rejects_a_wire_that_runs_onto_a_wide_band():
    """A 1 px wire for 70 % of the path, then a 9 px band: the widest tenth is the band's (the
    widest-tenth test passes), the median the wire's."""
    cfg = config.load_detect_config()
    img = np.full((512, 512), 0.45, np.float32)
    img[:210, 256] = 0.2  # the wire
    img[210:300, 252:261] = 0.3  # the band it runs onto
    path = np.column_stack([np.full(60, 256.0), np.linspace(0.0, 296.0, 60)])
    assert "most of its path" in verify.verify_scope_path(preprocess.smooth_frame(img), path, cfg)
    img[:210, 253:260] = 0.3  # a tube all along passes
    assert verify.verify_scope_path(preprocess.smooth_frame(img), path, cfg) == ""


def test_path_verification_rejects_a_band_wider_than_blur_can_make_the_tube():
    """A dark band 13 px wide (a bone slab at the border) is no 3 mm tube: blur widens the
    tube's FWHM by 1.3 at most."""
    cfg = config.load_detect_config()
    path = np.column_stack([np.full(60, 256.0), np.linspace(0.0, 290.0, 60)])
    reason = verify.verify_scope_path(preprocess.smooth_frame(_band_frame(0.45, 0.45, 13)), path, cfg)
    assert "wider than the scope" in reason


def test_normalise_from_min_keeps_what_the_percentile_clips_apart():
    """The 0.1th percentile of a mostly bright frame lies above a small dark structure: the
    default stretch clips it and a darker one to the same 0; ``from_min`` keeps them apart."""
    img = np.random.default_rng(0).uniform(0.5, 1.0, (512, 512)).astype(np.float32)
    img[10:20, 10:20] = 0.0  # 100 px each: together less than 0.1 % of the frame
    img[30:40, 10:20] = 0.3
    clipped = preprocess.normalise_image(img)
    assert clipped[15, 15] == 0.0 and clipped[35, 15] == 0.0
    kept = preprocess.normalise_image(img, from_min=True)
    assert kept[15, 15] == 0.0 and 0.25 < kept[35, 15] < 0.35
    assert kept.max() == 1.0 and kept[100:, 100:].min() > 0.45
    # A bright scope (invert): the same from the maximum.
    inv = preprocess.normalise_image(1.0 - img, invert=True, from_min=True)
    assert np.allclose(inv, kept, atol=1e-3)  # the percentiles mirror to within a sample
    assert preprocess.dark_clip_depth(1.0 - img, invert=True) == pytest.approx(preprocess.dark_clip_depth(img), abs=1e-3)


class _CountingSegmenter(classic.ClassicSegmenter):
    """The classic segmenter, counting its calls; ``blind`` calls return an empty mask."""

    def __init__(self, looks=(), blind: int = 0) -> None:
        super().__init__()
        self.calls, self.blind, self.looks = 0, blind, list(looks)

    def segment(self, image):
        self.calls += 1
        mask = super().segment(image)
        return np.zeros_like(mask) if self.calls <= self.blind else mask

    def second_looks(self, image):
        return self.looks


SECOND_LOOKS = {"second_look_below": 0.7}  # the classic second looks switched on (opt-in)


def test_second_looks_run_only_for_a_missing_or_unsure_tip():
    frame = _band_frame(0.6, 0.6, 7)
    later = _CountingSegmenter()
    sure = _CountingSegmenter([(later, True)])
    looks = config.load_detect_config(SECOND_LOOKS)
    assert config.load_detect_config().second_look_below == 0.0             # off by default (no cascade)
    first = detector.TipDetector(sure, config=looks).detect(frame)
    assert first.found and first.confidence >= 0.7 and later.calls == 0  # a sure tip: one look
    blind = _CountingSegmenter([(later, True)], blind=1)  # the first look finds nothing
    d = detector.TipDetector(blind, config=looks).detect(frame)
    assert later.calls == 1 and d.found and np.linalg.norm(d.uv - first.uv) < 0.5
    always = detector.TipDetector(_CountingSegmenter([(later, True)]),
                                  config=config.load_detect_config({"second_look_below": 1.1}))
    assert always.detect(frame).found and later.calls == 2  # a sure tip, but below 1.1
    # A later look that finds nothing leaves the tip found so far.
    nothing = _CountingSegmenter(blind=10**6)
    kept = detector.TipDetector(_CountingSegmenter([(nothing, False)]),
                                config=config.load_detect_config({"second_look_below": 1.1})).detect(frame)
    assert nothing.calls == 1 and kept.found and np.allclose(kept.uv, first.uv)
    assert classic.ClassicSegmenter(config.load_detect_config({"second_look_below": 0.0})
                                    ).second_looks(frame) == []
    # The look from the minimum only where the percentile stretch clips a part of the range.
    seg = classic.ClassicSegmenter(looks)
    assert [m for _, m in seg.second_looks(frame)] == [False]
    dark = frame.copy()
    dark[10:20, 10:20] = -0.5  # 100 px below 0.1 % of the frame: clipped by the stretch
    assert preprocess.dark_clip_depth(dark) > 0.5
    assert [m for _, m in seg.second_looks(dark)] == [True, False]


def test_learned_falls_back_to_classic_where_the_net_finds_no_tip(sim, monkeypatch):
    fr, _ = scope_frames(sim, 1, 21)[0]
    assert detector.TipDetector("learned").segmenter.fallback is None      # off by default (no cascade)
    det = detector.TipDetector("learned", config=config.load_detect_config({"learned_fallback": True}))
    seg = det.segmenter
    assert isinstance(seg.fallback, ridge_path.RidgePathDetector) and seg.second_look_below == 0.0
    sure = det.detect(fr.image)
    assert sure.found and np.linalg.norm(sure.uv - fr.tip_uv) <= 3.0
    # A found tip takes no fallback look, even below second_look_below (the refiner's is better).
    counting = _CountingSegmenter()
    seg.fallback = counting
    always = detector.TipDetector(seg, config=config.load_detect_config({"second_look_below": 1.1}))
    assert always.detect(fr.image).found and counting.calls == 0
    seg.fallback = classic.ClassicSegmenter()
    monkeypatch.setattr(seg, "segment", lambda image: np.zeros((128, 128), dtype=bool))
    blind = det.detect(fr.image)  # the network finds nothing: the classic detector's tip
    assert blind.found and np.linalg.norm(blind.uv - fr.tip_uv) <= 3.0
    off = detector.TipDetector("learned", config=config.load_detect_config({"learned_fallback": False}))
    assert off.segmenter.fallback is None and off.segmenter.second_looks(fr.image) == []
    monkeypatch.setattr(off.segmenter, "segment", lambda image: np.zeros((128, 128), dtype=bool))
    assert not off.detect(fr.image).found


@pytest.mark.parametrize("seed, occlusion, look", [
    (1155, True, {"second_look_min_clip": 10.0}),  # the ridge filter smoothed more
    (4827, False, {"second_look_sigmas_px": []}),  # the frame stretched from its minimum
])
def test_second_looks_find_a_tip_the_first_look_missed(sim, seed, occlusion, look):
    """Frames (synthetic head) where the one-look skeleton detector finds no tip; one second
    look alone (``look``: the other one switched off) finds it."""
    fr, _ = scope_frames(sim, 1, seed, occlusion=occlusion)[0]
    one = detector.TipDetector("skeleton", config=config.load_detect_config({"second_look_below": 0.0}))
    assert not one.detect(fr.image).found
    for cfg in (SECOND_LOOKS, {**SECOND_LOOKS, **look}):
        d = detector.TipDetector("skeleton", config=config.load_detect_config(cfg)).detect(fr.image)
        assert d.found and np.linalg.norm(d.uv - fr.tip_uv) <= 3.0
