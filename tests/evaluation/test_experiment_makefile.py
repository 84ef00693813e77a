"""The `make experiment` block: the paper's protocol as make would run it (dry run, no work)."""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("make") is None, reason="GNU make not installed")
def test_experiment_runs_the_protocol_once_per_seed(tmp_path):
    venv = tmp_path / "venv"  # stamped so the dry run shows no installation steps
    venv.mkdir()
    for stamp in (".stamp-system", ".stamp-torch", ".stamp-install"):
        (venv / stamp).touch()
        time.sleep(0.01)
    exp = tmp_path / "exp"
    r = subprocess.run(["make", "-n", "-C", str(REPO), f"EXP={exp}", f"VENV={venv}",
                        "CTENDO=ctendo", "EXP_JOBS=1", str(exp / "report" / "report.md")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    cmds = [line.split()[1] for line in r.stdout.splitlines() if line.startswith("ctendo ")]
    assert cmds[:3] == ["phantom", "segment-ct", "plan"]
    for stage in ("simulate", "register", "calibrate", "run-control", "evaluate"):
        assert stage in cmds
    assert cmds.index("evaluate") == len(cmds) - 1
    seeds = re.findall(r"run-control .*--seed (\d+) --out-dir \S+/run-(\d+)", r.stdout.replace(
        "\\\n", " "))
    assert sorted(seeds) == [(s, s) for s in "12345"]
    evaluate = r.stdout.replace("\\\n", " ").split("ctendo evaluate", 1)[1]
    for i in range(1, 6):
        assert f"{exp}/run-{i}/run.npz" in evaluate
    for flag in ("--path", "--calibration", "--calib-data", "--image-map", "--ct", "--out-dir"):
        assert flag in evaluate
