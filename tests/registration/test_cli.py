"""`ctendo simulate markers` and `ctendo register` end to end, and their exit-1 refusals."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from ctendo_cli import frames
from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import PATH, write_json
from ctendo_cli.io.slicer import read_itk_tfm
from ctendo_cli.registration.frame_graph import FrameGraph
from ctendo_cli.registration.rigid import transform_error

CORE = ("base_from_phantom", "base_from_carm", "base_from_endo", "phantom_from_carm",
        "endo_from_phantom", "base_from_camera")


def _run(*args):
    """In-process ``ctendo ...`` with main.run's handling of CtendoError (exit 1, one line)."""
    from ctendo_cli.cli.app import app
    import ctendo_cli.cli.register  # noqa: F401  (registers the commands)

    r = CliRunner().invoke(app, [str(a) for a in args])
    if isinstance(r.exception, CtendoError):
        return 1, r.output + f"ctendo: error: {r.exception}\n"
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r.exit_code, r.output


@pytest.fixture(scope="module")
def path_json(tmp_path_factory):
    """A small path.json: gamma_p frame tilted in CT, nostril -> target on the plane."""
    ct_from_plane = frames.trans(10.0, -120.0, 40.0) @ frames.rot_x(0.3) @ frames.rot_z(-0.4)
    xy = np.column_stack([np.linspace(0, 48, 20), 22 * np.linspace(0, 1, 20) ** 2])
    lps = frames.apply(ct_from_plane, np.column_stack([xy, np.zeros(20)]))
    p = tmp_path_factory.mktemp("plan") / "path.json"
    write_json(p, PATH, {"waypoints_lps": lps, "waypoints_plane": xy, "ct_from_plane": ct_from_plane,
                         "landmarks_lps": {"nostril": lps[0], "ostium": lps[10], "target": lps[-1]},
                         "d_o_mm": 0.5, "scope_radius_mm": 1.5})
    return p, ct_from_plane, xy


def test_simulate_then_register(tmp_path, bench, path_json):
    path, ct_from_plane, xy = path_json
    m = tmp_path / "markers.json"
    code, out = _run("simulate", "markers", "--path", path, "--seed", "3", "--out", m)
    assert code == 0, out
    first = m.read_bytes()
    assert _run("simulate", "markers", "--path", path, "--seed", "3", "--out", m)[0] == 0
    assert m.read_bytes() == first  # same seed, same bytes
    code, out = _run("register", m, "--path", path, "--out-dir", tmp_path / "reg")
    assert code == 0, out
    doc = json.loads((tmp_path / "reg" / "frames.json").read_text())
    names = {f"{t['to']}_from_{t['from']}" for t in doc["transforms"]}
    assert set(CORE) <= names and "ct_from_phantom" in names
    graph = FrameGraph.from_json(tmp_path / "reg" / "frames.json")
    rot, tr = transform_error(graph.get("base", "phantom"), bench.setup.base_from_phantom)
    assert tr < 3.0 and rot < np.radians(0.5)
    for name in names:  # every transform also as an ITK file that reads back to the same matrix
        to, frm = name.split("_from_")
        np.testing.assert_allclose(read_itk_tfm(tmp_path / "reg" / f"{name}.tfm"),
                                   graph.get(to, frm), atol=1e-9)
    assert np.allclose(graph.get("ct", "phantom"), ct_from_plane)
    tre = doc["tre"]["base_from_phantom"]
    assert tre["path"]["n_points"] == len(xy) and 0.1 < tre["targets"]["target"]["rms_mm"] < 3
    assert abs(doc["plane"]["image_plane_angle_deg"] - 0.5) < 0.3  # set-up tilt (0.4, -0.3) deg
    assert set(doc["bodies"]) == {"carm", "phantom", "endo", "base"}
    assert doc["rejected"] == [] and doc["fle"]["source"] == "estimated from residuals"
    assert doc["base_from_endo_source"] == "kinematics at q_measured"


def test_register_drops_a_displaced_marker(tmp_path):
    m = tmp_path / "markers.json"
    assert _run("simulate", "markers", "--outlier", "endo:E2:5", "--frames", "3", "--out", m)[0] == 0
    code, out = _run("register", m, "--fle-mm", "0.25", "--out-dir", tmp_path / "reg")
    assert code == 0, out
    doc = json.loads((tmp_path / "reg" / "frames.json").read_text())
    assert [(r["frame"], r["id"]) for r in doc["rejected"]] == [("endo", "E2")]
    assert doc["bodies"]["endo"]["kept"] == ["E1", "E3", "E4", "E5"]
    assert doc["fle"]["source"] == "given" and doc["fle"]["from_frame_spread_mm"] > 0


def _mutations():
    def few(d):
        d["bodies"]["phantom"]["markers"] = d["bodies"]["phantom"]["markers"][:2]

    def collinear(d):
        for k, mk in enumerate(d["bodies"]["phantom"]["markers"]):
            mk["body_mm"] = [20.0 * k, 0.0, 0.0]

    def stray_id(d):
        mk = d["bodies"]["carm"]["markers"][0]
        d["bodies"]["carm"]["measured"] = {"C99": mk.pop("measured_mm")}

    def duplicate(d):
        d["bodies"]["endo"]["markers"][1]["id"] = "E1"

    def nan(d):
        d["bodies"]["endo"]["markers"][2]["measured_mm"][0][1] = float("nan")

    def inf(d):
        d["bodies"]["carm"]["markers"][0]["body_mm"][0] = float("inf")

    def metres(d):
        for mk in d["bodies"]["phantom"]["markers"]:
            mk["body_mm"] = [x / 1000.0 for x in mk["body_mm"]]

    def no_q(d):
        del d["q_measured"]

    def no_carm(d):
        del d["bodies"]["carm"]

    return [(few, "at least 3 measured markers"), (collinear, "collinear"),
            (stray_id, "ids do not match"), (duplicate, "duplicate marker ids"),
            (nan, "NaN or Inf"), (inf, "NaN or Inf"), (metres, "look like metres"),
            (no_q, "q_measured missing"), (no_carm, "no body with frame")]


@pytest.mark.parametrize("mutate,message", _mutations(), ids=lambda x: getattr(x, "__name__", ""))
def test_bad_markers_exit_1_and_write_nothing(tmp_path, bench, mutate, message):
    doc = copy.deepcopy(bench.doc)
    mutate(doc)
    m = tmp_path / "markers.json"
    m.write_text(json.dumps(doc))  # json writes NaN/Infinity tokens, as a careless tool would
    out_dir = tmp_path / "reg"
    code, out = _run("register", m, "--out-dir", out_dir)
    assert code == 1
    assert message in out and str(m) in out
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_exit_codes_through_the_console_script(tmp_path, bench):
    doc = copy.deepcopy(bench.doc)
    doc["bodies"]["endo"]["markers"][1]["id"] = "E1"
    m = tmp_path / "markers.json"
    m.write_text(json.dumps(doc))
    r = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "register", str(m),
                        "--out-dir", str(tmp_path / "reg")], capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().startswith("ctendo: error:") and "duplicate" in r.stderr
    code, _ = _run("simulate", "markers", "--outlier", "endo-E2-5", "--out", tmp_path / "x.json")
    assert code == 2
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("static", [0.0, 0.3])
def test_register_separates_the_static_error_from_the_jitter(tmp_path, static):
    """30 averaged frames: the TRE uses the averaged markers' FLE, and frames.json says how
    much of it is static (what more frames would not remove)."""
    m = tmp_path / "markers.json"
    assert _run("simulate", "markers", "--fle-mm", "0.25", "--fle-static-mm", str(static),
                "--frames", "30", "--seed", "5", "--out", m)[0] == 0
    assert _run("register", m, "--out-dir", tmp_path / "reg")[0] == 0
    fle = json.loads((tmp_path / "reg" / "frames.json").read_text())["fle"]
    expected = np.sqrt(static ** 2 + 0.25 ** 2 / 30)
    assert fle["frames_per_marker"] == 30
    assert abs(fle["averaged_mm"] / expected - 1) < 0.3
    assert abs(fle["from_frame_spread_mm"] / 0.25 - 1) < 0.1
    if static:
        assert abs(fle["static_mm"] / static - 1) < 0.3
    else:
        assert fle["static_mm"] < 0.03
