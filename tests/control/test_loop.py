"""Closed-loop runs on the synthetic corridor: image feedback with faults, stuck joint, TCP, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctendo_cli.runs.closed_loop import run_session
from ctendo_cli.control.config import load_control_config
from ctendo_cli.control.inputs import load_inputs
from ctendo_cli.control.status import Status


@pytest.fixture(scope="module")
def xray():
    """A C-arm simulator over a smooth synthetic background (no CT needed)."""
    from ctendo_cli.phantom.setup import default_setup
    from ctendo_cli.phantom.xray import XraySimulator

    setup = default_setup()
    yy, xx = np.mgrid[0:setup.carm.height_px, 0:setup.carm.width_px]
    drr = (2.0 + 0.4 * np.sin(xx / 40.0) + 0.3 * np.cos(yy / 55.0)).astype(np.float32)
    return XraySimulator.from_drr(drr, setup)


def _inputs(case, calibrated=True):
    return load_inputs(path=case.path, cavity=case.cavity, frames_json=case.frames,
                       calibration=case.calibration if calibrated else None,
                       image_map=case.image_map)


def _kinematic_run(case):
    """(config, model, prepared run) of a kinematic-feedback run with daqp, from the bench's q."""
    from ctendo_cli.control.session import prepare_run
    from ctendo_cli.kinematics.system import load_system
    from ctendo_cli.phantom.setup import default_setup

    cfg = load_control_config({"qp": {"solver": "daqp"}})
    inp = _inputs(case)
    model = load_system(compensation=inp.compensation)
    prep = prepare_run(waypoints_plane=inp.waypoints_plane, ct_from_phantom=inp.ct_from_phantom,
                       sdf=inp.sdf, base_from_phantom_est=inp.base_from_phantom_est, model=model,
                       d_o_mm=inp.d_o_mm, config=cfg, feedback="kinematic",
                       q_init=default_setup().q_measure)
    return cfg, model, prep


def _check_safe(summary, arrays):
    assert summary["clearance_violation_ticks"] == 0, summary["min_clearance_mm"]
    assert summary["joint_limit_violation_ticks"] == 0
    assert summary["velocity_limit_violation_ticks"] == 0
    assert summary["min_clearance_mm"] >= summary["d_o_mm"]
    assert np.all(np.isfinite(arrays["tip_true_base"]))


def test_image_feedback_with_faults_reaches_the_target_safely(case, xray):
    cfg = load_control_config({"qp": {"solver": "daqp"}, "max_time_s": 40.0,
                               "sim": {"dropout_rate": 0.3, "outlier_rate": 0.1,
                                       "frozen_rate": 0.05, "latency_spike_ms": 200.0,
                                       "latency_spike_rate": 0.2}})
    arrays, meta, s = run_session(_inputs(case), cfg, feedback="image", seed=1, xray=xray)
    assert s["success"], (s["final_status"], s["final_error_mm"])
    assert s["final_error_mm"] <= 1.0 and s["waypoint_rmse_mm"] < 0.6
    _check_safe(s, arrays)
    inj = s["faults_injected"]
    assert inj["dropout"] > 0 and inj["outlier"] > 0 and inj["frozen"] > 0 and inj["latency_spike"] > 0
    det = s["detection"]
    from ctendo_cli.vision.config import load_detect_config

    assert det["method"] == load_detect_config().method  # the loop steers by detect-tip's default
    assert det["outliers"] >= 1 and det["frozen"] >= 1 and det["accepted"] > 20
    # gated measurements never enter the estimate: the fused ones are accurate
    assert det["localisation_rmse_phantom_mm"] < 1.0
    assert s["status_counts"].get("gated_outlier", 0) + s["status_counts"].get("no_detection", 0) > 0
    assert arrays["status"][-1] == Status.REACHED


def test_kinematic_only_and_uncalibrated_runs(case):
    # Calibration alone is compared: the path-slack margin reshapes the bend in this narrow
    # synthetic corridor differently for each model, which would mix its effect into the
    # final errors (test_qp covers the margin).
    cfg = load_control_config({"qp": {"solver": "daqp", "slack_margin_mm": 0.0}, "max_time_s": 30.0})
    a_cal, _, s_cal = run_session(_inputs(case), cfg, feedback="kinematic")
    assert s_cal["feedback"] == "kinematic" and s_cal["status_counts"].get("kinematic", 0) > 0
    assert np.all(np.isnan(a_cal["tip_measured_base"]))
    a_unc, _, s_unc = run_session(_inputs(case, calibrated=False), cfg, feedback="kinematic")
    assert not s_unc["calibrated"]
    # open loop: the registration error stays in the final error; without calibration the
    # bent scope ends further off than with it
    assert s_cal["reached"] and s_unc["reached"]
    assert s_unc["final_error_mm"] > s_cal["final_error_mm"]


def test_stuck_joint_is_detected_and_the_run_continues(case, xray):
    cfg = load_control_config({"qp": {"solver": "daqp"}, "max_time_s": 40.0,
                               "sim": {"stuck_joint": 0, "stuck_at_s": 1.0}})
    arrays, _, s = run_session(_inputs(case), cfg, feedback="image", seed=2, xray=xray)
    assert 0 in s["stuck_joints"]
    assert s["status_counts"].get("joint_stuck", 0) >= 1
    k = int(np.flatnonzero(arrays["status"] == Status.JOINT_STUCK)[0])
    assert arrays["t_s"][k] > 1.0                      # not before it stuck
    assert np.all(arrays["q_dot"][k:, 0] == 0.0)      # then no longer commanded
    assert s["success"]
    _check_safe(s, arrays)


def test_loop_over_tcp_against_the_simulated_plant(case):
    """The loop drives the simulated plant through the line protocol (no wall-clock pacing)."""
    from ctendo_cli.control.loop import run_loop
    from ctendo_cli.control.tcp_plant import LoopbackRobotServer, TcpPlant
    from ctendo_cli.kinematics.system import Compensation, load_system
    from ctendo_cli.phantom.sim_plant import SimPlant

    cfg, model, prep = _kinematic_run(case)
    sim = SimPlant(load_system(compensation=Compensation.paper()))
    with LoopbackRobotServer(model.q_min, model.q_max, model.qd_max, backend=sim,
                             watchdog_s=1.0) as srv:
        plant = TcpPlant(*srv.address, n_joints=11, timeout_s=1.0)
        res = run_loop(plant, None, prep.controller, prep.supervisor, prep.tracker, None,
                       q0=prep.q0, dt_s=cfg.qp.dt_s, max_time_s=2.0)
    assert res.final_status == Status.STOPPED_TIMEOUT and res.ticks == 200
    moved = np.linalg.norm(sim.true_tip() - prep.info["start_base"])
    assert moved > 3.0  # it drove the robot: ~2 s at a few mm/s


def test_watchdog_stop_ends_the_loop(case):
    from ctendo_cli.control.loop import run_loop
    from ctendo_cli.devices import JointState

    cfg, model, prep = _kinematic_run(case)

    class DyingPlant:
        def __init__(self):
            self.k, self.q, self.stopped = 0, None, False

        def start(self, q0):
            self.q = q0.copy()
            return JointState(0.0, self.q.copy())

        def step(self, q_dot, dt):
            self.k += 1
            self.q = self.q + q_dot * dt
            return JointState(self.k * dt, self.q.copy(), self.k < 50, "robot reports WATCHDOG")

        def stop(self):
            self.stopped = True

    plant = DyingPlant()
    res = run_loop(plant, None, prep.controller, prep.supervisor, prep.tracker, None,
                   q0=prep.q0, dt_s=0.01, max_time_s=5.0)
    assert res.final_status == Status.STOPPED_WATCHDOG and plant.stopped
    assert res.log.status[-1] == Status.STOPPED_WATCHDOG and "WATCHDOG" in res.message


# ----------------------------------------------------------------------------- CLI
def _cli(args):
    from typer.testing import CliRunner

    from ctendo_cli.cli.main import app

    return CliRunner().invoke(app, args)


def test_cli_kinematic_run_writes_readable_outputs(case, tmp_path):
    out = tmp_path / "run"
    r = _cli(["--quiet", "run-control", "--path", str(case.path), "--cavity", str(case.cavity),
              "--frames", str(case.frames), "--calibration", str(case.calibration),
              "--feedback", "kinematic", "--solver", "daqp", "--max-time", "30",
              "--out-dir", str(out)])
    assert r.exit_code == 0, r.output
    assert r.stdout.strip().endswith("run.json")
    doc = json.loads((out / "run.json").read_text())
    assert doc["schema"] == "ctendo.run_summary/1" and doc["reached"]
    assert doc["status_names"][str(int(Status.REACHED))] == "reached"
    assert doc["config"]["qp"]["solver"] == "daqp"
    from ctendo_cli.evaluation.inputs import load_run

    run = load_run(out / "run.npz")  # the evaluate stage reads it
    assert run.n_samples == doc["ticks"] and run.tip_source == "true"


@pytest.mark.parametrize("tre_mm, warned", [(0.3, False), (0.9, True)])
def test_cli_warns_when_the_margin_does_not_cover_the_registration_error(case, tmp_path,
                                                                         tre_mm, warned):
    from ctendo_cli.io.artifacts import FRAMES, read_json, write_json

    doc = read_json(case.frames, FRAMES)
    doc = {k: v for k, v in doc.items() if k not in ("schema", "manifest")}
    doc["tre"] = {"base_from_phantom": {"path": {"max_rms_mm": tre_mm}}}
    fr = write_json(tmp_path / "frames.json", FRAMES, doc)
    out = tmp_path / "run"
    r = _cli(["run-control", "--path", str(case.path), "--cavity", str(case.cavity),
              "--frames", str(fr), "--calibration", str(case.calibration),
              "--feedback", "kinematic", "--solver", "daqp", "--max-time", "1",
              "--out-dir", str(out)])
    assert r.exit_code == 0, r.output
    assert ("exceeds the dampers' extra margin" in r.output) == warned
    assert json.loads((out / "run.json").read_text())["registration_predicted_tre_mm"] == tre_mm


@pytest.mark.parametrize("args,code,msg", [
    (["--plant", "robot"], 2, "'sim'"),
    (["--detector", "lisa"], 2, "classic"),
    (["--solver", "gurobi"], 2, "clarabel"),
    (["--feedback", "image"], 2, "--image-map"),
    (["--stuck-joint", "12@3"], 2, "1..11"),
])
def test_cli_usage_errors(case, tmp_path, args, code, msg):
    out = tmp_path / "run"
    r = _cli(["run-control", "--path", str(case.path), "--cavity", str(case.cavity),
              "--frames", str(case.frames), "--feedback", "kinematic", "--out-dir", str(out),
              *args])
    assert r.exit_code == code
    assert msg in r.output
    assert not out.exists()


def test_cli_bad_input_files_exit_1_and_write_nothing(case, tmp_path):
    from ctendo_cli.cli.main import run

    out = tmp_path / "run"
    base = ["run-control", "--path", str(case.path), "--cavity", str(case.cavity),
            "--frames", str(case.frames), "--feedback", "kinematic", "--out-dir", str(out)]
    wrong = list(base)
    wrong[wrong.index("--cavity") + 1] = str(case.frames)  # a frames.json as the cavity
    missing = list(base)
    missing[missing.index("--frames") + 1] = str(tmp_path / "nope.json")
    for argv, needle in ((wrong, "not a readable NPZ"), (missing, "file not found")):
        with pytest.raises(SystemExit) as e:
            run(argv)
        assert e.value.code == 1
        assert not out.exists()
