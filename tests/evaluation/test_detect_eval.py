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
