"""Fixtures: a synthetic cavity written as cavity.npz, landmark files, a CLI runner."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).parent))
from plan_synthetic import make_cavity  # noqa: E402

from ctendo_cli.errors import CtendoError  # noqa: E402
from ctendo_cli.io.artifacts import CAVITY, write_npz  # noqa: E402
from ctendo_cli.io.slicer import write_fiducials  # noqa: E402
from ctendo_cli.segmentation.sdf import SignedDistanceField  # noqa: E402


def _write_cavity(folder: Path, **kw):
    mask, sdf, A, lm = make_cavity(**kw)
    folder.mkdir(parents=True, exist_ok=True)
    write_npz(folder / "cavity.npz", CAVITY, {"mask": mask, "sdf_mm": sdf, "ijk_to_lps": A},
              meta={"frame": "ct (LPS)", "units": "mm"})
    write_fiducials(folder / "landmarks.mrk.json", lm)
    return folder / "cavity.npz", folder / "landmarks.mrk.json", SignedDistanceField(sdf, A), lm


@pytest.fixture(scope="session")
def cavity_case(tmp_path_factory):
    """(cavity.npz, landmarks.mrk.json, SignedDistanceField, landmarks) with a polyp."""
    return _write_cavity(tmp_path_factory.mktemp("cavity"), polyp=True)


@pytest.fixture(scope="session")
def blocked_case(tmp_path_factory):
    return _write_cavity(tmp_path_factory.mktemp("blocked"), blocked=True)


class Result:
    def __init__(self, code: int, output: str):
        self.exit_code = code
        self.output = output


@pytest.fixture
def run_cli():
    """Invoke ``ctendo ...`` in-process, with main.run's error handling (exit 1 + one line)."""
    from ctendo_cli.cli.app import app
    import ctendo_cli.cli.plan  # noqa: F401  (registers the command)

    def run(*args: str) -> Result:
        r = CliRunner().invoke(app, [str(a) for a in args])
        if isinstance(r.exception, CtendoError):
            return Result(1, r.output + f"ctendo: error: {r.exception}\n")
        if r.exception is not None and not isinstance(r.exception, SystemExit):
            raise r.exception
        return Result(r.exit_code, r.output)

    return run
