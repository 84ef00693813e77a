"""Landmark proposal (issue #24): against the phantom's truth, errors with reasons, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctendo_cli.cli.main import main
from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation.landmarks_eval import _in_sinus
from ctendo_cli.io.artifacts import CAVITY, write_npz
from ctendo_cli.landmarks.config import load_landmarks_config
from ctendo_cli.landmarks.nostril import choose_opening
from ctendo_cli.landmarks.propose import propose_landmarks
from ctendo_cli.landmarks.route import first_neck
from ctendo_cli.planning.landmarks import read_landmarks

NEED_MM = 2.0  # d_o + scope radius of configs/endoscope.toml


def _propose(cav, **cfg):
    return propose_landmarks(cav.sdf_mm, cav.ijk_to_lps, cav.info["openings"],
                             config=load_landmarks_config(cfg), required_clearance_mm=NEED_MM)


def _truth(ph):
    return {k: np.asarray(v, float) for k, v in ph.anatomy.landmarks_lps.items()}


def test_segment_records_the_nostril_opening(open_case):
    ph, cav = open_case
    (op,) = cav.info["openings"]
    # the vestibule opens straight forward (-y, anterior) through the skin, a few mm in front
    # of the nostril landmark
    assert np.dot(op["outward_lps"], [0, -1, 0]) > 0.9
    assert 20 < op["area_mm2"] < 400
    d = np.asarray(op["centre_lps"]) - _truth(ph)["nostril"]
    assert 3.0 < -d[1] < 10.0 and np.hypot(d[0], d[2]) < 3.0


def test_proposal_matches_the_phantom(open_case):
    ph, cav = open_case
    truth = _truth(ph)
    p = _propose(cav)
    assert np.linalg.norm(p.points_lps["nostril"] - truth["nostril"]) <= 3.0
    assert np.linalg.norm(p.points_lps["ostium"] - truth["ostium"]) <= 2.0
    truth_arr = {"labels": ph.anatomy.labels, "ijk_to_lps": ph.anatomy.ijk_to_lps}
    assert _in_sinus(truth_arr, truth, p.points_lps["target"], 4.0)
    assert p.clearance_mm["target"] >= 3.0
    # the ostium's diameter is the phantom's canal's (drawn 6-7 mm; the field's wall sits half
    # a voxel out, the route runs on voxel centres)
    assert abs(p.ostium_diameter_mm - ph.anatomy.params.ostium_diameter) < 1.5
    assert all(0.0 <= c <= 1.0 for c in p.confidence.values())
    assert "diameter" in p.descriptions["ostium"]
    # the route starts at the opening and ends in the sinus
    assert np.linalg.norm(p.route_lps[0] - truth["nostril"]) < 8.0


def test_clearance_rule_takes_the_widest_point(open_case):
    _, cav = open_case
    depth = _propose(cav)
    widest = _propose(cav, target_rule="clearance")
    assert widest.clearance_mm["target"] >= depth.clearance_mm["target"] - 1e-6
    assert widest.clearance_mm["target"] <= widest.info["sinus_peak_clearance_mm"] + 1e-6
    # both targets lie on one plane with the nostril and the ostium (through the canal)
    n = np.cross(depth.points_lps["ostium"] - depth.points_lps["nostril"],
                 depth.points_lps["target"] - depth.points_lps["nostril"])
    n /= np.linalg.norm(n)
    assert abs(n @ (widest.points_lps["target"] - depth.points_lps["nostril"])) < 1e-6


def test_blocked_ostium_is_refused_with_the_reason(blocked_case):
    _, cav = blocked_case
    with pytest.raises(CtendoError, match="no maxillary sinus on the left side.*blocked ostium"):
        _propose(cav)


def test_no_sinus_on_the_other_side(open_case):
    _, cav = open_case
    with pytest.raises(CtendoError, match="no maxillary sinus on the right side.*other side"):
        _propose(cav, side="right")


def test_an_ostium_narrower_than_the_scope_is_refused(open_case):
    _, cav = open_case
    with pytest.raises(CtendoError, match="narrower than the 8.0 mm the scope needs"):
        propose_landmarks(cav.sdf_mm, cav.ijk_to_lps, cav.info["openings"],
                          config=load_landmarks_config(), required_clearance_mm=4.0)


def test_first_neck_finds_the_canal_not_a_later_narrowing():
    # sinus (10 mm) -> canal (3 mm, 4 samples) -> meatus (6) -> corridor narrower (2.5) -> nostril
    prof = np.array([10, 9, 7, 5, 3.1, 3.0, 3.05, 3.1, 4.5, 6, 6, 2.5, 2.5, 5, 5], float)
    i_min, lo, hi = first_neck(prof, recovery_mm=1.0, flat_mm=0.25)
    assert i_min == 5 and (lo, hi) == (4, 7)
    assert first_neck(np.linspace(10, 2, 20), recovery_mm=1.0, flat_mm=0.25) is None


def test_choose_opening_by_side():
    a = {"centre_lps": [20.0, -80, 0], "outward_lps": [0, -1, 0], "area_mm2": 80.0}
    b = {"centre_lps": [-20.0, -80, 0], "outward_lps": [0, -1, 0], "area_mm2": 70.0}
    tiny = {"centre_lps": [40.0, -80, 0], "outward_lps": [0, -1, 0], "area_mm2": 3.0}
    assert choose_opening([b, a, tiny], "left", min_area_mm2=15) is a   # LPS +x: patient's left
    assert choose_opening([b, a, tiny], "right", min_area_mm2=15) is b
    with pytest.raises(CtendoError, match="no nostril"):
        choose_opening([tiny], "left", min_area_mm2=15)


def _write_cavity(path, cav, *, openings=True):
    meta = {"frame": "ct-lps", "units": "mm"}
    if openings:
        meta["openings"] = cav.info["openings"]
    write_npz(path, CAVITY, {"mask": cav.mask, "sdf_mm": cav.sdf_mm, "ijk_to_lps": cav.ijk_to_lps},
              meta=meta)
    return path


def test_cli_writes_markups_that_plan_accepts(open_case, tmp_path, capsys):
    ph, cav = open_case
    npz = _write_cavity(tmp_path / "cavity.npz", cav)
    ref = tmp_path / "truth.json"
    ref.write_text(json.dumps({k: v.tolist() for k, v in _truth(ph).items()}))
    out = tmp_path / "lm" / "landmarks.mrk.json"
    assert main(["landmarks", str(npz), "--out", str(out), "--reference", str(ref)]) == 0
    doc = json.loads(out.read_text())
    (markup,) = doc["markups"]
    assert markup["coordinateSystem"] == "LPS"
    assert [c["label"] for c in markup["controlPoints"]] == ["nostril", "ostium", "target"]
    assert all(c["description"].startswith("ctendo landmarks") for c in markup["controlPoints"])
    report = json.loads((tmp_path / "lm" / "landmarks.json").read_text())
    assert report["schema"] == "ctendo.landmarks/1"
    assert report["distance_to_reference_mm"]["ostium"] <= 2.0
    lm = read_landmarks(out)
    assert np.allclose(lm["ostium"], report["landmarks_lps"]["ostium"])
    path = tmp_path / "plan" / "path.json"
    assert main(["plan", str(npz), "--landmarks", str(out), "--out", str(path)]) == 0
    assert path.is_file()


def test_cli_refuses_with_one_line_and_writes_nothing(blocked_case, open_case, tmp_path, capsys):
    _, blocked = blocked_case
    npz = _write_cavity(tmp_path / "blocked.npz", blocked)
    out = tmp_path / "lm" / "landmarks.mrk.json"
    capsys.readouterr()
    assert main(["landmarks", str(npz), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "no maxillary sinus on the left side" in err and "Traceback" not in err
    assert not out.exists() and not (tmp_path / "lm" / "landmarks.json").exists()
    old = _write_cavity(tmp_path / "old.npz", open_case[1], openings=False)
    assert main(["landmarks", str(old), "--out", str(out)]) == 1
    assert "run segment-ct again" in capsys.readouterr().err
    assert main(["landmarks", str(npz), "--out", str(tmp_path / "x.json")]) == 2
    assert main(["landmarks", str(npz), "--out", str(out), "--side", "up"]) == 2
