"""Tip detection figures per family: intervals, counting, detectors at a frame's pixel size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ctendo_cli.evaluation import detect_eval as de


def test_wilson_interval_brackets_the_proportion():
    lo, hi = de.wilson(97, 100)
    assert lo < 0.97 < hi and hi - lo < 0.08
    assert de.wilson(0, 10)[0] == 0.0 and de.wilson(10, 10)[1] == 1.0
    assert all(math.isnan(x) for x in de.wilson(0, 0))


def test_figures_count_successes_misses_and_false_finds():
    rows = [{"has_scope": True, "found": True, "error_px": 0.4, "time_s": 0.01},
            {"has_scope": True, "found": True, "error_px": 5.0, "time_s": 0.01},
            {"has_scope": True, "found": False, "error_px": 0.2, "time_s": 0.01},
            {"has_scope": False, "found": True, "error_px": math.inf, "time_s": 0.02},
            {"has_scope": False, "found": False, "error_px": math.inf, "time_s": 0.02}]
    f = de.figures(rows)
    assert (f["n_scope"], f["n_success"], f["n_empty"], f["n_false_found"]) == (3, 1, 2, 1)
    assert f["success"] == pytest.approx(1 / 3) and f["median_error_px"] == pytest.approx(0.4)
    assert f["median_ms"] == pytest.approx(10.0)


def test_rows_rejudged_at_a_confidence_threshold():
    rows = [{"has_scope": True, "found": True, "error_px": 0.5, "confidence": 0.9},
            {"has_scope": True, "found": True, "error_px": 0.5, "confidence": 0.4},
            {"has_scope": True, "found": False, "error_px": 9.0, "confidence": 0.95},
            {"has_scope": False, "found": True, "error_px": math.inf, "confidence": 0.8},
            {"has_scope": False, "found": False, "error_px": math.inf, "confidence": 0.2}]
    assert de.at_threshold(rows, 0.3) == (2 / 3, 1, 2)
    assert de.at_threshold(rows, 0.85) == (1 / 3, 0, 2)
    assert de.at_threshold(rows, 0.99) == (0.0, 0, 2)


def test_totals_over_families_count_every_frame_without_a_scope():
    def fam(success, ff, empty, conf):
        rows = [{"has_scope": False, "confidence": conf, "error_px": math.inf}] * empty
        return {"m": {"success": success, "n_false_found": ff, "n_empty": empty, "rows": rows}}

    res = {"rings": fam(0.5, 1, 4, 0.6), "wires": fam(0.25, 2, 3, 0.6),
           "own-renderer": fam(0.1, 0, 2, 0.9), "no-scope": fam(math.nan, 5, 10, 0.9)}
    t = de.totals(res, "m")
    assert (t["false_found"], t["n_empty"]) == (8, 19)
    assert t["worst_unseen"] == ("wires", 0.25)   # own-renderer is no unseen family
    t8 = de.totals(res, "m", 0.8)                 # re-judged: only the 0.9-confidence rows
    assert t8["false_found"] == 12 and t8["worst_unseen"] is None  # these rows hold no scope
    line = de.format_totals("m", t)
    assert "8/19 (42.1 %" in line and "25.0 % (wires" in line


def test_a_threshold_leaves_at_most_k_false_finds_and_the_unseen_families_are_summed():
    def rows(scope_conf, empty_conf):
        return ([{"has_scope": True, "confidence": c, "error_px": 0.5} for c in scope_conf]
                + [{"has_scope": False, "confidence": c, "error_px": math.inf} for c in empty_conf])

    res = {"rings": {"m": {"rows": rows([0.9, 0.7, 0.5], [0.8, 0.6])}},
           "wires": {"m": {"rows": rows([0.95, 0.3], [0.8, 0.2])}},
           "own-renderer": {"m": {"rows": rows([0.99], [])}}}
    # the frames without a scope, surest first: 0.8, 0.8, 0.6, 0.2
    assert de.threshold_for_false_finds(res, "m", 0) > 0.8
    assert de.threshold_for_false_finds(res, "m", 1) > 0.8   # a tie: both 0.8s, or neither
    thr = de.threshold_for_false_finds(res, "m", 2)
    assert 0.6 < thr <= 0.8
    t = de.totals(res, "m", thr)
    assert t["false_found"] == 2 and t["unseen_families"] == 2
    assert t["unseen_points"] == pytest.approx(100 * (2 / 3 + 1 / 2))   # own-renderer not counted
    assert de.threshold_for_false_finds(res, "m", 4) == 0.0              # every one allowed
    assert "summed 116.7 of 200 points" in de.format_totals("m", t, thr)


def test_every_family_is_named_and_an_unknown_one_is_refused():
    names = de.family_names()
    assert {"own-renderer", "generator", "rings", "ct-drr", "head-drr", "no-scope"} <= set(names)
    from ctendo_cli.errors import CtendoError

    with pytest.raises(CtendoError, match="unknown X-ray family"):
        de.family_frames("nope", 1)


def test_evaluation_runs_a_detector_per_pixel_size():
    det = de.Detectors("classic")
    frames = de.family_frames("scale-0.8", 3, seed=1)
    rows = de.run_family(det, frames, pixel_known=True)
    assert len(rows) == 3 and set(det._cache) == {0.8}
    assert det._cache[0.8].config.pixel_mm == 0.8
    for r, f in zip(rows, frames):
        assert r["has_scope"] == f.has_scope and np.isfinite(r["time_s"])


def test_candidate_recall_counts_frames_whose_tip_the_method_judged():
    from ctendo_cli.vision.types import TipDetection

    class Judged:
        """Answers the first candidate; the truth lies 2 px from the second in frame 0 and 20 px
        from every candidate in frame 1."""

        def detect(self, image, pixel_mm=None):
            cands = np.array([[10.0, 10.0], [50.0, 52.0]])
            return TipDetection(True, cands[0].copy(), 0.9, 0.001, 7.0, candidates_uv=cands)

    frames = [de.EvalFrame(np.zeros((64, 64)), np.array([50.0, 50.0]), True, 0.42),
              de.EvalFrame(np.zeros((64, 64)), np.array([30.0, 30.0]), True, 0.42),
              de.EvalFrame(np.zeros((64, 64)), np.full(2, np.nan), False, 0.42)]
    rows = de.run_family(Judged(), frames, pixel_known=False)
    assert [r.get("in_candidates") for r in rows] == [True, False, None]
    f = de.figures(rows)
    assert f["candidate_recall"] == pytest.approx(0.5) and f["n_success"] == 0
    assert "tip among candidates 50.0 %" in de.format_row("x", "heatmap", f)
    # a method that reports no candidates has no such figure
    for r in rows:
        r.pop("in_candidates", None)
    assert math.isnan(de.figures(rows)["candidate_recall"])
    assert "candidates" not in de.format_row("x", "classic", de.figures(rows))


def _tube_frames(tmp_path):
    """Three 200 x 260 frames: two with a dark tube from the left border to a tip, one empty;
    written as a TIFF stack, with the true tips."""
    import cv2

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:200, 0:260]
    tips = [(140.0, 90.0), (170.0, 120.0), None]
    pages = []
    for tip in tips:
        img = np.full((200, 260), 0.7) + rng.normal(0, 0.02, (200, 260))
        if tip is not None:
            u, v = tip
            img[np.where(xx <= u, np.abs(yy - v), np.hypot(xx - u, yy - v)) <= 3.5] = 0.2
        pages.append(np.round(np.clip(img, 0, 1) * 60000).astype(np.uint16))
    p = tmp_path / "bench.tif"
    assert cv2.imwritemulti(str(p), pages)
    return p, tips


def _truth(tmp_path, tips, sources):
    from ctendo_cli.io.artifacts import TIPS, write_json

    rows = [{"source": s, "found": t is not None, **({"u": t[0], "v": t[1]} if t else {})}
            for s, t in zip(sources, tips)]
    path = tmp_path / "truth.json"
    write_json(path, TIPS, {"frames": rows, "method": "by hand", "summary": {}})
    return path


def test_labelled_frames_from_a_tips_json_and_from_a_frames_npz(tmp_path):
    from ctendo_cli.errors import CtendoError

    p, tips = _tube_frames(tmp_path)
    truth = _truth(tmp_path, tips, [f"bench.tif[{k}]" for k in range(3)])
    frames, known = de.labelled_frames(p, truth=truth, pixel_mm=0.42)
    assert known and [f.has_scope for f in frames] == [True, True, False]
    assert np.allclose(frames[1].tip_uv, tips[1]) and np.all(np.isnan(frames[2].tip_uv))
    assert all(f.pixel_mm == 0.42 for f in frames)
    assert de.labelled_frames(p, truth=truth)[1] is False      # a TIFF records no pixel size
    res = de.evaluate_detection([], ["classic"], n=0, labelled={"file:bench.tif": (frames, known)})
    f = res["file:bench.tif"]["classic"]
    assert (f["n_scope"], f["n_success"], f["n_empty"], f["n_false_found"]) == (2, 2, 1, 0)
    # truth that does not fit the frames is an error naming the file
    with pytest.raises(CtendoError, match="holds 2 frames, bench.tif holds 3"):
        de.labelled_frames(p, truth=_truth(tmp_path, tips[:2], ["bench.tif[0]", "bench.tif[1]"]))
    with pytest.raises(CtendoError, match=r"frames\[1\] is 'other.png'"):
        de.labelled_frames(p, truth=_truth(tmp_path, tips, ["bench.tif[0]", "other.png", "bench.tif[2]"]))
    with pytest.raises(CtendoError, match="no truth"):
        de.labelled_frames(p)
    # simulate xray's frames file carries its own truth and pixel size
    from ctendo_cli.io.artifacts import XRAY_FRAMES, write_npz

    npz = tmp_path / "frames.npz"
    imgs = np.stack([fr.image.astype(np.float32) / 60000 for fr in frames])
    write_npz(npz, XRAY_FRAMES, {"images": imgs, "tip_uv": np.array([tips[0], tips[1], (0.0, 0.0)]),
                                 "has_scope": np.array([True, True, False]), "masks": imgs > 0.5,
                                 "centerlines_base": np.zeros((3, 2, 3))}, meta={"pixel_mm_at_iso": 0.42})
    frames2, known2 = de.labelled_frames(npz)
    assert known2 and [f.has_scope for f in frames2] == [True, True, False] and frames2[0].pixel_mm == 0.42


def test_eval_detect_script_on_labelled_frames(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    p, tips = _tube_frames(tmp_path)
    truth = _truth(tmp_path, tips, [f"bench.tif[{k}]" for k in range(3)])
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "eval_detect.py"
    out = tmp_path / "e.json"
    r = subprocess.run([sys.executable, str(script), "--methods", "classic", "--frames", str(p), "--truth",
                        str(truth), "--pixel-mm", "0.42", "--json", str(out), "--false-finds", "0"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "classic at most 0 false found (confidence >= " in r.stdout
    res = json.loads(out.read_text())
    assert list(res) == ["file:bench.tif"] and res["file:bench.tif"]["classic"]["n_success"] == 2
    r = subprocess.run([sys.executable, str(script), "--methods", "classic", "--frames", str(p)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "no truth" in r.stderr and "bench.tif" in r.stderr


def test_calibrate_tip_heatmap_takes_frames_with_a_tips_json(tmp_path):
    """The heat-map calibration reads the same pair: frames detect-tip reads, their tips JSON."""
    import subprocess
    import sys

    from ctendo_cli.vision import heatmap_calibrate as hc

    p, tips = _tube_frames(tmp_path)
    truth = _truth(tmp_path, tips, [f"bench.tif[{k}]" for k in range(3)])
    got = list(hc.labelled_frames(p, pixel_mm=0.42, scope_diameter_mm=3.0, truth=truth))
    assert len(got) == 3 and np.allclose(got[0][1], tips[0]) and np.all(np.isnan(got[2][1]))
    assert got[0][0].dtype == np.float32 and got[0][2] == pytest.approx(3.0 / 0.42)
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "calibrate-tip-heatmap", "--weights",
                        str(tmp_path / "w.pt"), "--truth", str(truth)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--truth needs --frames" in r.stderr


def test_a_frame_without_a_pixel_size_is_detected_at_the_default_one():
    """Labelled frames of mixed files: each frame at its own pixel size where it has one."""
    from ctendo_cli.vision.types import TipDetection

    seen = []

    class Recorder:
        def detect(self, image, *, pixel_mm=None):
            seen.append(pixel_mm)
            return TipDetection(True, np.zeros(2), 1.0, 0.001)

    frames = [de.EvalFrame(np.zeros((40, 40)), np.zeros(2), True, px) for px in (0.3, math.nan)]
    de.run_family(Recorder(), frames, pixel_known=True)
    assert seen == [0.3, None]
    de.run_family(Recorder(), frames, pixel_known=False)
    assert seen[2:] == [None, None]
