"""ctendo sweep (issue #22): a real LocalCluster against the serial run, resuming, failures."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from ctendo_cli.cli.main import main, run_captured
from ctendo_cli.errors import CtendoError
from ctendo_cli.sweep.run import run_sweep
from ctendo_cli.sweep.spec import load_sweep, parse_seeds
from ctendo_cli.sweep.summary import per_case_figures

TINY = """
name = "tiny"
kind = "closed-loop"
phantom_seeds = "0-1"
noise_seeds = [0, 1]
configs = ["calibrated"]
max_time_s = 1.0
phantom_args = ["--spacing", "1.0"]
"""


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep")
    (d / "tiny.toml").write_text(TINY)
    spec = load_sweep(d / "tiny.toml")
    s = run_sweep(spec, d / "serial", runner=run_captured, scheduler="none")
    return d, spec, s


def test_serial_sweep_writes_cases_as_the_stages_do(serial):
    d, _, s = serial
    assert s["n_cases"] == 6 and s["n_failed"] == 0
    case = d / "serial" / "cases" / "phantom-1"
    for f in ("phantom/ct", "segment/cavity.npz", "plan/path.json", "register/frames.json",
              "calib/calibration.json", "calib/image_map.json", "run-calibrated-seed-0/run.json"):
        assert (case / f).exists(), f
    assert {(r["seed"], r["noise_seed"]) for r in s["rows"]} == {(0, 0), (0, 1), (1, 0), (1, 1)}
    md = (d / "serial" / "summary.md").read_text()
    assert "## By config" in md and "## By seed" in md and "95 % CI" in md
    assert (d / "serial" / "figures" / "by_config.png").stat().st_size > 1000


def test_local_cluster_of_two_workers_gives_the_serial_figures(serial, tmp_path):
    d, spec, s = serial
    out = tmp_path / "dask"
    # phantom-0 copied from the serial run (its record matches: skipped); phantom-1 and every
    # run are computed on the cluster
    shutil.copytree(d / "serial" / "cases" / "phantom-0", out / "cases" / "phantom-0",
                    ignore=shutil.ignore_patterns("run-*"), symlinks=True)
    s2 = run_sweep(spec, out, runner=run_captured, scheduler="local", workers=2)
    assert s2["scheduler"] == "LocalCluster of 2 workers"
    assert s2["n_skipped"] == 1 and s2["n_failed"] == 0
    assert per_case_figures(s2) == per_case_figures(s)


def test_an_interrupted_sweep_reruns_only_unfinished_cases(serial, tmp_path):
    d, spec, s = serial
    out = tmp_path / "resume"
    shutil.copytree(d / "serial", out, symlinks=True)
    shutil.rmtree(out / "cases" / "phantom-1" / "run-calibrated-seed-1")  # as if killed in it
    s2 = run_sweep(spec, out, runner=run_captured, scheduler="none")
    assert s2["n_skipped"] == 5
    assert per_case_figures(s2) == per_case_figures(s)


def test_a_failed_scan_is_reported_and_the_others_finish(serial, tmp_path):
    d, _, _ = serial
    cohort = tmp_path / "cts"
    cohort.mkdir()
    shutil.copytree(d / "serial" / "cases" / "phantom-0" / "phantom", cohort / "good")
    (cohort / "broken").mkdir()
    (cohort / "broken" / "a.dcm").write_text("not DICOM")
    (tmp_path / "cohort.toml").write_text('name = "c"\nkind = "cohort"\nct_dir = "cts"\n')
    out = tmp_path / "out"
    assert main(["--quiet", "sweep", str(tmp_path / "cohort.toml"), "--out-dir", str(out),
                 "--scheduler", "none"]) == 0
    s = json.loads((out / "summary.json").read_text())
    rows = {r["scan"]: r for r in s["rows"]}
    assert "not a DICOM file" in rows["broken"]["error"]
    assert rows["good"]["landmarks"] == "given" and rows["good"]["path_length_mm"] > 20
    assert s["planned"]["k"] == 1 and s["n_failed"] == 1
    # again: the good scan is done; a changed CT file makes it stale
    args = ["--quiet", "sweep", str(tmp_path / "cohort.toml"), "--out-dir", str(out), "--scheduler", "none"]
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["n_skipped"] == 1
    one = sorted((cohort / "good" / "ct").iterdir())[0]
    st = one.stat()
    os.utime(one, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["n_skipped"] == 0


@pytest.mark.parametrize("text, message", [
    ('name = "x"\nkind = "closed-loop"\nphantom_seeds = "3-1"\n', "runs backwards"),
    ('name = "x"\nkind = "closed-loop"\nphantom_seeds = [-1]\n', ">= 0"),
    ('name = "x"\nkind = "closed-loop"\nconfigs = ["fast"]\n', "unknown configs"),
    ('name = "x"\nkind = "closed-loop"\nseeds = 3\n', "seeds"),
    ('name = "x"\nkind = "cohort"\n', "needs ct_dir"),
    ('name = "x"\nkind = "cohort"\nct_dir = "nowhere"\n', "not a folder"),
    ('name = "x"\nkind = "warp"\n', "kind"),
    ("name = \n", "not valid TOML"),
])
def test_bad_sweep_files_name_the_field(tmp_path, text, message):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(CtendoError, match=message):
        load_sweep(p)


def test_parse_seeds():
    assert parse_seeds("0-2,5", "s") == [0, 1, 2, 5]
    assert parse_seeds(4, "s") == [4]
    with pytest.raises(ValueError):
        parse_seeds("a-b", "s")


def test_unreachable_scheduler_is_one_line(serial, tmp_path, capsys):
    d, _, _ = serial
    rc = main(["sweep", str(d / "tiny.toml"), "--out-dir", str(tmp_path / "o"),
               "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "2"])
    assert rc == 1
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 2 s" in capsys.readouterr().err


def test_sigterm_stops_with_one_line_and_the_sweep_resumes(serial, tmp_path):
    import subprocess
    import sys
    import time

    d, spec, s = serial
    out = tmp_path / "term"
    shutil.copytree(d / "serial", out, symlinks=True)
    for run in (out / "cases").glob("phantom-*/run-*"):
        shutil.rmtree(run)
    p = subprocess.Popen([sys.executable, "-m", "ctendo_cli.cli.main", "sweep", str(d / "tiny.toml"),
                          "--out-dir", str(out), "--scheduler", "none"],
                         stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    t0 = time.time()
    while not list((out / "cases").glob("phantom-*/run-*/case.json")) and time.time() - t0 < 120:
        time.sleep(0.2)
    p.terminate()
    err = p.communicate(timeout=60)[1]
    assert p.returncode == 1, err
    assert "interrupted:" in err and "run the same command again to resume" in err
    assert "Traceback" not in err
    s2 = run_sweep(spec, out, runner=run_captured, scheduler="none")
    assert s2["n_skipped"] >= 3  # both phantoms and the run finished before the signal
    assert per_case_figures(s2) == per_case_figures(s)


def test_own_named_configs_and_a_detector_axis(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\nkind = "closed-loop"\nphantom_seeds = "0-1"\n'
                 'configs = ["calibrated", "slow-camera"]\ndetectors = ["classic", "learned"]\n'
                 '[config_args]\nslow-camera = ["--fps", "2"]\n')
    from ctendo_cli.sweep.cases import expand

    spec = load_sweep(p)
    runs = [c for c in expand(spec) if c.kind == "run"]
    assert len(runs) == 2 * 2 * 2
    slow = next(c for c in runs if c.id == "phantom-1/run-slow-camera-learned-seed-1")
    assert slow.params["flags"] == ["--fps", "2"] and slow.params["detector"] == "learned"


def test_the_closed_loop_sweep_files_load():
    from pathlib import Path

    # (the cohort sweep names a folder `make sweep-cohort` makes first: checked by its target)
    files = sorted(p for p in (Path(__file__).resolve().parents[2] / "configs" / "sweeps").glob("*.toml")
                   if p.stem != "cohort-phantoms")
    assert len(files) >= 2
    specs = {p.stem: load_sweep(p) for p in files}
    assert specs["closed-loop-detectors"].detectors == ["classic", "heatmap"]
    assert len(parse_seeds(specs["closed-loop-detectors"].phantom_seeds, "seeds")) == 20


def test_a_detector_study_is_summarised_per_config_and_detector(tmp_path):
    from ctendo_cli.sweep.summary import CONFIG_BY_DETECTOR, summarise, write_summary

    p = tmp_path / "s.toml"
    p.write_text('name = "x"\nkind = "closed-loop"\nphantom_seeds = "0-1"\n'
                 'configs = ["calibrated", "faults"]\ndetectors = ["classic", "heatmap"]\n')
    spec = load_sweep(p)

    def record(seed, config, detector, wp, tip):
        row = {"seed": seed, "noise_seed": seed, "config": config, "detector": detector, "success": True,
               "time_to_target_s": 10.0, "final_error_mm": 0.3, "waypoint_rmse_mm": wp,
               "min_clearance_mm": 0.6, "clearance_violation_ticks": 0, "joint_limit_violation_ticks": 0,
               "velocity_limit_violation_ticks": 0, "tip_estimate_rmse_mm": tip}
        return {"id": f"phantom-{seed}/run-{config}-{detector}-seed-{seed}", "status": "ok", "row": row}

    records = [record(s, c, d, 0.2 + 0.1 * (d == "classic") + 0.05 * s, 0.3 if c == "faults" else None)
               for s in (0, 1) for c in ("calibrated", "faults") for d in ("classic", "heatmap")]
    s = summarise(spec, records)
    pairs = s["by"][CONFIG_BY_DETECTOR]
    assert list(pairs) == ["calibrated / classic", "calibrated / heatmap", "faults / classic", "faults / heatmap"]
    assert all(f["runs"] == 2 for f in pairs.values())
    # RMS over the pair's runs: classic 0.30 and 0.35 mm, heatmap 0.20 and 0.25 mm
    assert pairs["faults / classic"]["waypoint_rmse_mm"] == pytest.approx((0.5 * (0.3 ** 2 + 0.35 ** 2)) ** 0.5)
    assert pairs["calibrated / heatmap"]["waypoint_rmse_mm"] == pytest.approx((0.5 * (0.2 ** 2 + 0.25 ** 2)) ** 0.5)
    assert pairs["faults / heatmap"]["tip_estimate_rmse_mm"] == pytest.approx(0.3)
    assert pairs["calibrated / heatmap"]["tip_estimate_rmse_mm"] is None
    md = write_summary(s, tmp_path / "out")["md"].read_text()
    assert f"## By {CONFIG_BY_DETECTOR}" in md and "| faults / heatmap | 2 |" in md
