"""The ``classic`` method (:mod:`ctendo_cli.vision.ridge_path`): its library blocks against the
libraries they stand in for, and the tip on frames drawn here, not by the project's renderer."""

from __future__ import annotations

import numpy as np
import pytest

from ctendo_cli.vision import config, detector, ridge, ridge_path


def _tube_frame(*, rings: bool = False, n: int = 512, width_px: float = 7.0, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray]:
    """(n, n) frame: a tube ``width_px`` wide curving in from the left border (a quarter arc:
    no straight shaft) to a hemispherical end, optionally crossed by two thin dark rings darker
    than it; smooth background, blur, noise. Returns the frame and the tip (2,) px (the end
    cap's centre)."""
    import cv2

    rng = np.random.default_rng(seed)
    k = n / 512.0
    bg = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 25.0 * k)
    img = 0.6 + 2.0 * (bg - bg.mean())
    # A circle's arc of radius 0.45 n from the left border (angle 90 deg) up to 20 deg.
    t = np.radians(np.linspace(90.0, 20.0, 300))
    line = np.column_stack([0.45 * n * np.cos(t), 0.25 * n + 0.45 * n * np.sin(t)])
    tip = line[-1]
    sc = 16  # cv2's sub-pixel shift
    pts = np.round(line * sc).astype(np.int32).reshape(-1, 1, 2)
    mask = np.zeros((n, n), np.uint8)
    cv2.polylines(mask, [pts], False, 1, int(round(width_px)), cv2.LINE_AA, shift=4)
    cv2.circle(mask, tuple(int(v) for v in np.round(tip * sc)), int(round(width_px / 2 * sc)), 1, -1,
               cv2.LINE_AA, shift=4)
    img = np.where(mask > 0, 0.25, img).astype(np.float32)
    if rings:
        for c in (line[60], line[130]):
            cv2.circle(img, tuple(int(v) for v in np.round((c + [25.0 * k, -10.0 * k]) * sc)),
                       int(40 * k * sc), 0.1, 2, cv2.LINE_AA, shift=4)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0.0, 0.01, (n, n)).astype(np.float32)
    return img, tip


def test_hessian_tubeness_is_skimage_sato():
    """Without the edge term, the OpenCV tubeness is skimage's Sato filter at one scale."""
    import cv2
    from skimage.filters import sato

    img = cv2.GaussianBlur(np.random.default_rng(0).random((96, 96)).astype(np.float32), (0, 0), 2.0)
    inner = (slice(8, -8), slice(8, -8))  # borders: the two pad differently
    for sigma in (1.0, 2.5):
        ours = ridge.hessian_tubeness(img, sigma)[inner]
        ref = sato(img, [sigma], black_ridges=True)[inner]
        assert np.abs(ours - ref).max() <= 0.08 * ref.max()
        assert np.corrcoef(ours.ravel(), ref.ravel())[0, 1] > 0.99
    # The edge term removes a step edge's response and keeps a line's.
    step = np.zeros((64, 64), np.float32)
    step[:, 32:] = 1.0
    bar = np.ones((64, 64), np.float32)
    bar[:, 30:34] = 0.0
    assert ridge.hessian_tubeness(step, 1.5, 1.0).max() < 0.3 * ridge.hessian_tubeness(step, 1.5).max()
    assert ridge.hessian_tubeness(bar, 1.5, 1.0)[32, 31] > 0.5 * ridge.hessian_tubeness(bar, 1.5)[32, 31]


def test_border_tree_is_mcp_geometric_from_the_border():
    """The Dijkstra tree's costs are skimage's MCP_Geometric's from every border pixel, and the
    lengths that path_gain sums along it are those of the traced paths."""
    from skimage.graph import MCP_Geometric

    rng = np.random.default_rng(1)
    belief = rng.random((30, 40)).astype(np.float32)
    passable = rng.random((30, 40)) > 0.2
    flat, cum, parent, step = ridge_path.border_tree(belief, passable, 0.05)
    h, w = belief.shape
    cost = np.where(passable, 1.05 - belief.astype(float), -1.0)  # negative: impassable
    starts = [(r, c) for r in range(h) for c in range(w)
              if (r in (0, h - 1) or c in (0, w - 1)) and passable[r, c]]
    ref, _ = MCP_Geometric(cost).find_costs(starts)
    reach = np.isfinite(cum)
    assert np.allclose(cum[reach], ref.ravel()[flat][reach], atol=1e-6)
    assert np.all(~np.isfinite(ref.ravel()[flat][~reach]))
    gain = ridge_path.path_gain(cum, parent, step, 0.5)
    for end in rng.choice(np.flatnonzero(reach), 20, replace=False):
        p = ridge_path.trace_path(parent, flat, int(end), w)
        length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
        assert gain[end] == pytest.approx(length - cum[end] / 0.5, abs=1e-6)
        assert p[0, 0] in (0, w - 1) or p[0, 1] in (0, h - 1)  # it starts on the border


def test_ridge_end_cuts_where_the_ridge_fades_for_good():
    shaft, contour = np.ones(60), np.full(40, 0.2)
    assert ridge_path.ridge_end(np.concatenate([shaft, contour]), 0.35, 3, 10) in range(58, 62)
    assert ridge_path.ridge_end(np.concatenate([shaft, contour]), 0.1, 3, 10) == 99  # not faint enough
    dip = np.concatenate([shaft, np.full(5, 0.1), shaft])  # a gap the ridge comes back after
    assert ridge_path.ridge_end(dip, 0.35, 3, 10) == len(dip) - 1


@pytest.mark.parametrize("rings", [False, True])
def test_classic_finds_a_curved_tube_crossed_by_rings(rings):
    """A tube with no straight shaft (the skeleton method finds nothing here), crossed by rings
    darker than it: the tip within 1 px."""
    img, tip = _tube_frame(rings=rings)
    det = detector.TipDetector("classic").detect(img)
    assert det.found, det.reason
    assert np.linalg.norm(det.uv - tip) < 1.0


def test_classic_follows_the_pixel_size():
    """At 0.25 mm/px (the 3 mm scope 12 px wide) with the pixel size given, the same tube is
    found; told the default 0.42 mm/px, the 12 px tube is too wide for the scope."""
    img, tip = _tube_frame(width_px=12.0, n=768)
    at = detector.TipDetector("classic", config=config.load_detect_config({"pixel_mm": 0.25}))
    det = at.detect(img)
    assert det.found and np.linalg.norm(det.uv - tip) < 3.0
    assert not detector.TipDetector("classic").detect(img).found


def test_classic_finds_nothing_without_a_tube_from_the_border():
    import cv2

    rng = np.random.default_rng(3)
    noise = (0.6 + rng.normal(0.0, 0.02, (384, 384))).astype(np.float32)
    ring = noise.copy()
    cv2.circle(ring, (190, 190), 80, 0.2, 7)  # a tube-wide ring that never reaches the border
    for img in (noise, ring):
        det = detector.TipDetector("classic").detect(img)
        assert not det.found


def test_classic_judges_at_most_ridge_candidates_paths(monkeypatch):
    """Bounded time: however many lines a frame holds, at most ``ridge_candidates`` paths reach
    the tip tests."""
    import cv2

    img = np.full((512, 512), 0.7, np.float32)
    rng = np.random.default_rng(4)
    for _ in range(20):  # wires from border to border, none with an end
        a, b = rng.uniform(0, 512, 2), rng.uniform(0, 512, 2)
        a[rng.integers(2)] = 0.0
        b[rng.integers(2)] = 511.0
        cv2.line(img, tuple(int(v) for v in a), tuple(int(v) for v in b), 0.3, 7)
    calls = []
    orig = ridge_path.RidgePathDetector._accept
    monkeypatch.setattr(ridge_path.RidgePathDetector, "_accept",
                        lambda self, *a: calls.append(1) or orig(self, *a))
    cfg = config.load_detect_config({"ridge_candidates": 3})
    detector.TipDetector("classic", config=cfg).detect(img)
    assert 1 <= len(calls) <= 3


def test_ridge_filter_setting_is_checked():
    with pytest.raises(Exception, match="ridge_filter"):
        config.load_detect_config({"ridge_filter": "frangi"})
    img, tip = _tube_frame()
    sato = detector.TipDetector("classic", config=config.load_detect_config({"ridge_filter": "sato"}))
    det = sato.detect(img)
    assert det.found and np.linalg.norm(det.uv - tip) < 1.0


def test_classic_judges_the_candidate_nearest_the_prior_first():
    """Two tubes from the border, both the scope's width: without a prior the longer one's tip,
    with a tracker's prediction near the shorter one's tip, that one."""
    import cv2

    rng = np.random.default_rng(5)
    img = np.full((512, 512), 0.7, np.float32)
    cv2.line(img, (0, 150), (330, 150), 0.25, 7)   # long: tip near (330, 150)
    cv2.line(img, (0, 380), (200, 380), 0.25, 7)   # short: tip near (200, 380)
    img = cv2.GaussianBlur(img, (0, 0), 1.0) + rng.normal(0.0, 0.01, img.shape).astype(np.float32)
    det = detector.TipDetector("classic")
    plain = det.detect(img)
    assert plain.found and abs(plain.uv[1] - 150.0) < 2.0 and plain.uv[0] > 320.0
    near = det.detect(img, prior_uv=np.array([195.0, 385.0]))
    assert near.found and abs(near.uv[1] - 380.0) < 2.0 and 190.0 < near.uv[0] < 205.0
