"""benchmarks/eval_detect.py's set table and pooled figures (the acceptance figures of issue #6)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / "eval_detect.py"
_spec = importlib.util.spec_from_file_location("eval_detect", _PATH)
eval_detect = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(eval_detect)


def _rows(per_phantom: dict[str, tuple[int, int]], no_scope: int = 0, false_finds: int = 0) -> list[dict]:
    """Rows as run_frames makes them: per phantom (hits, misses), plus frames without a scope."""
    rows = []
    for ph, (hits, misses) in per_phantom.items():
        for k in range(hits + misses):
            e = 0.4 if k < hits else float("inf")
            rows.append({"phantom": ph, "has_scope": True, "found": k < hits, "error_px": e,
                         "along_px": 0.1 if k < hits else None, "time_s": 0.004, "reason": ""})
    for k in range(no_scope):
        rows.append({"phantom": "none", "has_scope": False, "found": k < false_finds, "error_px": None,
                     "along_px": None, "time_s": 0.004, "reason": ""})
    return rows


def test_set_names_expand_groups_in_order_without_repeats():
    assert eval_detect.set_names("checks") == ["A", "B", "C", "D"]
    assert eval_detect.set_names("A,checks,held-out") == ["A", "B", "C", "D", "held-out"]
    names = eval_detect.set_names("outside-dev")
    assert names[0] == "held-out" and len(names) == 17
    assert not set(names) & set(eval_detect.GROUPS["development"])


def test_unknown_set_name_is_an_error_naming_the_choices():
    with pytest.raises(SystemExit, match="unknown set 'Z'.*held-out"):
        eval_detect.set_names("A,Z")


def test_seeds_of_a_named_set():
    ph, syn, seed = eval_detect.seeds_of("held-out")
    assert ph == [300, 301, 302, 303, 304, 305] and syn == [400, 401, 402, 403, 404, 405] and seed == 7


def test_figures_count_misses_and_false_finds():
    r = eval_detect.figures(_rows({"a": (98, 2), "b": (100, 0)}, no_scope=50, false_finds=1))
    assert r["frames_with_scope"] == 200 and r["misses"] == 2
    assert r["success_rate"] == pytest.approx(0.99)
    assert r["false_found"] == 1 and r["false_found_rate"] == pytest.approx(0.02)
    assert r["median_error_px"] == pytest.approx(0.4)


def test_phantom_bootstrap_widens_with_clustered_misses():
    # Same 20 misses of 2000 frames: spread over 20 phantoms, or all in one.
    spread = eval_detect.phantom_interval(_rows({f"p{i}": (99, 1) for i in range(20)}))
    clustered = eval_detect.phantom_interval(
        _rows({"p0": (80, 20), **{f"p{i}": (100, 0) for i in range(1, 20)}}))
    for lo, hi in (spread, clustered):
        assert lo <= 0.99 <= hi
    assert spread[1] - spread[0] < 1e-9  # every phantom alike: no spread at all
    assert clustered[0] < 0.985 and clustered[1] >= 0.999
    assert np.isnan(eval_detect.phantom_interval([])[0])
