"""All-or-nothing outputs: the staging folder, outputs kept on failure, a folder in an
output's place, and SIGTERM during a stage's writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from ctendo_cli.errors import CtendoError
from ctendo_cli.io.artifacts import StagedOutputs, atomic_path


def _tree(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def test_all_outputs_land_together_and_nothing_else(tmp_path):
    out = tmp_path / "out"
    with StagedOutputs() as st:
        st.path(out / "a.txt").write_text("a")
        st.path(out / "b.txt").write_text("b")
        assert not (out / "a.txt").exists()  # nothing in place before the end
    assert _tree(tmp_path) == ["out", "out/a.txt", "out/b.txt"]


def test_failure_keeps_old_outputs_and_removes_staging_and_new_folders(tmp_path):
    (tmp_path / "a.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with StagedOutputs() as st:
            st.path(tmp_path / "a.txt").write_text("new")
            st.path(tmp_path / "new" / "deep" / "b.txt").write_text("b")
            raise RuntimeError("stage failed")
    assert (tmp_path / "a.txt").read_text() == "old"
    assert _tree(tmp_path) == ["a.txt"]


def test_output_name_taken_by_a_folder_names_the_output(tmp_path):
    (tmp_path / "b.json").mkdir()
    (tmp_path / "a.txt").write_text("old")
    with pytest.raises(CtendoError, match="b.json: this output name is taken by a folder"):
        with StagedOutputs() as st:
            st.path(tmp_path / "a.txt").write_text("new")
            st.path(tmp_path / "b.json").write_text("{}")
    assert (tmp_path / "a.txt").read_text() == "old"
    assert _tree(tmp_path) == ["a.txt", "b.json"]


def test_single_file_writes_inside_a_stage_join_it(tmp_path):
    with pytest.raises(RuntimeError):
        with StagedOutputs():
            with atomic_path(tmp_path / "x.txt") as p:
                p.write_text("x")
            raise RuntimeError
    assert _tree(tmp_path) == []


def test_folder_output_replaces_the_old_folder(tmp_path):
    (tmp_path / "ct").mkdir()
    (tmp_path / "ct" / "old.dcm").write_text("old")
    with StagedOutputs() as st:
        d = st.folder(tmp_path / "ct")
        (d / "new.dcm").write_text("new")
    assert _tree(tmp_path) == ["ct", "ct/new.dcm"]


def test_sigterm_while_writing_leaves_nothing(tmp_path):
    """SIGTERM while `ctendo phantom` writes its 100 DICOM slices: exit 130, one line, and
    neither outputs nor a staging folder left behind."""
    out = tmp_path / "ph"
    proc = subprocess.Popen([sys.executable, "-m", "ctendo_cli.cli.main", "phantom", "--seed", "0",
                             "--out-dir", str(out)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # wait until the stage is writing (its staging folder exists)
        if out.exists() and any(p.name.startswith(".ctendo-staging-") for p in out.iterdir()):
            break
        time.sleep(0.02)
    else:
        proc.kill()
        pytest.fail("the phantom never started writing")
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    lines = err.decode().strip().splitlines()
    assert proc.returncode == 130, err
    assert len(lines) == 1 and "interrupted" in lines[0]
    assert not out.exists() or _tree(out) == []


def test_a_stage_in_another_thread_does_not_join_this_ones_staging(tmp_path):
    """Stages run side by side in one process (a Dask worker's threads): a single-file write
    in one thread lands with its own outputs, not with another thread's open stage."""
    import threading

    other = threading.Thread(target=lambda: _write_one(tmp_path / "other.txt"))
    with pytest.raises(RuntimeError):
        with StagedOutputs() as st:
            st.path(tmp_path / "mine.txt").write_text("mine")
            other.start()
            other.join()
            raise RuntimeError("this stage fails")
    assert _tree(tmp_path) == ["other.txt"]


def _write_one(path):
    with atomic_path(path) as p:
        p.write_text("other")
