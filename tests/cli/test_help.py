"""Help of every command is usable in an 80-column terminal (issue #23): nothing cut with "…",
option names whole, flags without a metavar, -h = --help; notes on stderr stay one line."""

import os
import re
import subprocess
import sys

import pytest
import typer
from rich.cells import cell_len

from ctendo_cli.cli.main import app, main


def _walk(command, path=()):
    yield path, command
    for name, sub in (getattr(command, "commands", None) or {}).items():
        yield from _walk(sub, (*path, name))


COMMANDS = list(_walk(typer.main.get_command(app)))


def _options(command):
    """(long names, is flag) of the visible options of ``command``, --help included."""
    out = []
    for param in command.params:
        if getattr(param, "param_type_name", "") != "option" or getattr(param, "hidden", False):
            continue
        names = [o for o in (*param.opts, *param.secondary_opts) if o.startswith("--")]
        out.append((names, bool(param.is_flag or param.count)))
    out.append((["--help"], True))
    return out


def _help(capsys, monkeypatch, argv, columns=80):
    monkeypatch.setenv("COLUMNS", str(columns))
    code = main(list(argv))
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return captured.out


@pytest.mark.parametrize("path,command", COMMANDS, ids=[" ".join(p) or "ctendo" for p, _ in COMMANDS])
def test_help_fits_80_columns(path, command, capsys, monkeypatch):
    text = _help(capsys, monkeypatch, [*path, "--help"])
    assert "Usage: ctendo" in text
    assert "…" not in text
    assert "<bool>" not in text
    too_long = [line for line in text.splitlines() if cell_len(line) > 80]
    assert not too_long, too_long
    for names, is_flag in _options(command):
        for name in names:
            assert re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text), name
            if is_flag:  # a flag shows no value after its name
                assert not re.search(rf"{re.escape(name)}(\s+-\w)?\s+<", text), name
    assert _help(capsys, monkeypatch, [*path, "-h"]) == text


@pytest.mark.parametrize("argv", [[], ["run-control"], ["simulate", "xray"]])
def test_help_wide_terminal(argv, capsys, monkeypatch):
    text = _help(capsys, monkeypatch, [*argv, "--help"], columns=200)
    assert "…" not in text and "<bool>" not in text
    assert max(cell_len(line) for line in text.splitlines()) <= 200


@pytest.mark.parametrize("argv", [["run-control", "--bogus"], ["nosuch"],
                                  ["simulate", "xray", "--seed", "abc"]])
def test_usage_error_exit_2(argv, capsys, monkeypatch):
    """A usage mistake is exit 2 and one line naming it, with where to look."""
    monkeypatch.setenv("COLUMNS", "80")
    assert main(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("ctendo: error: ")
    assert argv[-1] in lines[0] or argv[-2] in lines[0]
    assert "-h`)" in lines[0]


def test_help_without_terminal_subprocess():
    env = {**os.environ, "COLUMNS": "80"}
    proc = subprocess.run([sys.executable, "-m", "ctendo_cli.cli.main", "run-control", "-h"],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert "--latency-spike-rate" in proc.stdout and "…" not in proc.stdout
    assert all(cell_len(line) <= 80 for line in proc.stdout.splitlines())


@pytest.mark.parametrize("func,prefix", [("note", ""), ("warn", "warning: ")])
def test_console_line_not_wrapped(func, prefix):
    message = " ".join(["word"] * 40)  # 199 characters, many places to wrap
    code = (f"from ctendo_cli.cli import console; console.set_quiet(False); "
            f"console.{func}({message!r})")
    env = {**os.environ, "COLUMNS": "80"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == prefix + message + "\n"
