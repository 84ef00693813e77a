"""One robot model throughout: register and calibrate record the model they used (name and
sha256 of its URDF), run-control refuses inputs made with another one unless
--allow-model-mismatch, and --robot-urdf selects the model of the run."""

from __future__ import annotations

import json

import numpy as np

from ctendo_cli.cli.main import main
from ctendo_cli.kinematics.arm import load_robot_config, robot_model_id, urdf_from_config


def _vendor_urdf(tmp_path):
    """The built-in arm with a flange 40 mm longer: another model, as a vendor's later URDF."""
    cfg = load_robot_config()
    cfg = cfg.model_copy(update={"flange": cfg.flange.model_copy(update={"d_mm": cfg.flange.d_mm + 40.0})})
    p = tmp_path / "vendor.urdf"
    p.write_text(urdf_from_config(cfg))
    return p


def _frames_with(case, tmp_path, model):
    doc = json.loads(case.frames.read_text())
    doc["robot_model"] = model
    p = tmp_path / "frames.json"
    p.write_text(json.dumps(doc))
    return p


def _run(case, frames, out, capsys, *extra):
    code = main(["run-control", "--path", str(case.path), "--cavity", str(case.cavity), "--frames",
                 str(frames), "--feedback", "kinematic", "--max-time", "0.3", "--out-dir", str(out),
                 *extra])
    return code, capsys.readouterr().err.strip().splitlines()


def test_models_differ_by_their_urdf(tmp_path):
    a, b = robot_model_id(None), robot_model_id(_vendor_urdf(tmp_path))
    assert a["urdf_sha256"] != b["urdf_sha256"] and len(a["urdf_sha256"]) == 64
    assert robot_model_id(None) == a  # the built-in model is one model


def test_registration_with_another_model_is_refused(case, tmp_path, capsys):
    vendor = robot_model_id(_vendor_urdf(tmp_path))
    frames = _frames_with(case, tmp_path, vendor)
    code, err = _run(case, frames, tmp_path / "run", capsys)
    assert code == 1 and len(err) == 1
    assert "frames.json" in err[0] and "robot model" in err[0] and "--allow-model-mismatch" in err[0]
    assert not (tmp_path / "run").exists()
    code, err = _run(case, frames, tmp_path / "run", capsys, "--allow-model-mismatch")
    assert code == 0 and any("robot model" in line for line in err)


def test_the_same_urdf_on_both_sides_runs(case, tmp_path, capsys):
    urdf = _vendor_urdf(tmp_path)
    frames = _frames_with(case, tmp_path, robot_model_id(urdf))
    code, err = _run(case, frames, tmp_path / "run", capsys, "--robot-urdf", str(urdf))
    assert code == 0 and not any("robot model" in line for line in err)
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["robot_model"]["urdf_sha256"] == robot_model_id(urdf)["urdf_sha256"]
    with np.load(tmp_path / "run" / "run.npz") as z:
        assert len(z["t_s"]) > 0


def test_register_records_its_model_and_refuses_a_far_cross_check(case, tmp_path, capsys):
    markers = tmp_path / "markers.json"
    assert main(["simulate", "markers", "--path", str(case.path), "--out", str(markers)]) == 0
    assert main(["register", str(markers), "--path", str(case.path), "--out-dir", str(tmp_path / "a")]) == 0
    doc = json.loads((tmp_path / "a" / "frames.json").read_text())
    assert doc["robot_model"]["urdf_sha256"] == robot_model_id(None)["urdf_sha256"]
    capsys.readouterr()
    code = main(["register", str(markers), "--path", str(case.path), "--out-dir", str(tmp_path / "b"),
                 "--robot-urdf", str(_vendor_urdf(tmp_path))])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "cross-check failed" in err[0]
    assert not (tmp_path / "b").exists()
