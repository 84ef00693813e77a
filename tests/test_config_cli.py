import subprocess
import sys

import pytest

from ctendo_cli import config
from ctendo_cli.config import StrictModel, load_section
from ctendo_cli.errors import CtendoError


class _Cfg(StrictModel):
    step_mm: float = 1.0
    planner: str = "rrt"


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_config_precedence_and_unknown_keys(tmp_path, monkeypatch):
    monkeypatch.setattr(config, "CONFIG_DIR", tmp_path)
    (tmp_path / "plan.toml").write_text("step_mm = 0.5\n")
    assert load_section("plan", _Cfg).step_mm == 0.5
    user = tmp_path / "user.toml"
    user.write_text("[plan]\nstep_mm = 0.25\nplanner = 'rrtstar'\n")
    config.set_user_config(user)
    try:
        c = load_section("plan", _Cfg, {"planner": "bitstar", "step_mm": None})
        assert (c.step_mm, c.planner) == (0.25, "bitstar")
        user.write_text("[plan]\nstepmm = 0.25\n")
        with pytest.raises(CtendoError, match="stepmm"):
            load_section("plan", _Cfg)
    finally:
        config.set_user_config(None)
    bad = tmp_path / "bad.toml"
    bad.write_text("[plan\n")
    with pytest.raises(CtendoError, match="not valid TOML"):
        config.set_user_config(bad)
    bad.write_text("[pln]\nstep_mm = 0.25\n")  # a misspelt section is not silently ignored
    with pytest.raises(CtendoError, match=r"unknown section \[pln\]"):
        config.set_user_config(bad)


def test_help_lists_every_stage():
    r = _run("--help")
    assert r.returncode == 0
    for stage in ("phantom", "segment-ct", "landmarks", "plan", "register", "calibrate", "detect-tip",
                  "run-control", "evaluate", "simulate", "sweep"):
        assert stage in r.stdout


def test_usage_error_exits_2_and_missing_config_exits_1(tmp_path):
    assert _run("no-such-command").returncode == 2
    r = _run("--config", str(tmp_path / "none.toml"), "plan", "--help")
    assert r.returncode == 1
    assert "none.toml: config file not found" in r.stderr
    assert "Traceback" not in r.stderr
