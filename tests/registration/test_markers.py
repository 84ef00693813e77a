"""markers.json parsing: the hand-filled forms (tracker map, single triple, occluded markers)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.registration.bench import register_bench
from ctendo_cli.registration.config import RegisterConfig
from ctendo_cli.registration.markers import parse_markers


def test_measured_map_single_triples_and_unseen_markers(bench):
    doc = copy.deepcopy(bench.doc)
    carm = doc["bodies"]["carm"]
    # A tracker export keyed by id, single [x, y, z] per marker; C6 occluded (no measurement).
    carm["measured"] = {m["id"]: m.pop("measured_mm")[0] for m in carm["markers"][:5]}
    carm["markers"][5].pop("measured_mm")
    ms = parse_markers(doc, "m.json")
    c = ms.bodies["carm"]
    assert c.ids == ["C1", "C2", "C3", "C4", "C5"] and c.unseen == ["C6"]
    assert np.array_equal(c.n_frames, np.ones(5, int))
    reg = register_bench(ms, bench.base_from_endo, config=RegisterConfig())
    assert reg.truth_error["phantom_from_carm"]["translation_mm"] < 1e-9


def test_measured_twice_and_bad_units_are_refused(bench):
    doc = copy.deepcopy(bench.doc)
    m = doc["bodies"]["endo"]["markers"][0]
    doc["bodies"]["endo"]["measured"] = {"E1": m["measured_mm"]}
    with pytest.raises(CtendoError, match="measured twice"):
        parse_markers(doc, "m.json")
    doc = copy.deepcopy(bench.doc)
    doc["units"] = "m"
    with pytest.raises(CtendoError, match="expects mm"):
        parse_markers(doc, "m.json")


def test_metres_in_the_camera_frame_are_named(bench):
    doc = copy.deepcopy(bench.doc)
    for mk in doc["bodies"]["endo"]["markers"]:
        mk["measured_mm"] = [[x / 1000.0 for x in f] for f in mk["measured_mm"]]
    with pytest.raises(CtendoError, match="measured positions coordinates look like metres"):
        parse_markers(doc, "m.json")
