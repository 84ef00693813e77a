"""A corpus of bad inputs for every command, and the runner that holds each to the error contract
(``make badinput``; a short form runs in ``make test``).

The contract (README, "Errors"): a bad file or flag ends the command with exit 1 (bad data) or
2 (usage), one line on stderr that names the file or the flag, no traceback, nothing written
(outputs that existed before are byte-identical, no temporary or staging files are left), within
:data:`MAX_SECONDS` and :data:`MAX_RSS_MB`.

A case is a command line over a *case folder* holding copies of good inputs (the *base*: the
outputs of the pipeline on a small phantom, :func:`build_base`) of which one is broken by the
case's ``prepare``. The runner snapshots the case folder before the command and compares after,
so "nothing written" covers every output, temp file and staging folder at once. Each command
runs in its own process (``ctendo`` as a user runs it); its time and peak memory come from
``os.wait4`` in a minimal launcher process (a child's peak RSS counts the memory of the
process it was forked from).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

MAX_SECONDS = 10.0
MAX_RSS_MB = 1024.0

# The base: file name in the base folder -> how the pipeline made it (see build_base).
BASE_FILES = ("ct", "landmarks.mrk.json", "cavity.npz", "path.json", "markers.json", "frames.json",
              "calib-data.npz", "calibration.json", "image-points.json", "image_map.json",
              "xray.npz", "run.npz", "run.json")


@dataclass
class Case:
    """One bad input: ``argv`` (after ``ctendo``) with ``{c}`` for the case folder; the base
    files it needs (``uses``) are copied there, then ``prepare(case_dir)`` breaks one; the error
    line must contain one of ``names``; ``short``: also in the CI form."""

    name: str
    argv: list[str]
    uses: tuple[str, ...] = ()
    prepare: Callable[[Path], None] | None = None
    names: tuple[str, ...] = ()
    short: bool = False


@dataclass
class Outcome:
    name: str
    code: int
    stderr: str
    seconds: float
    rss_mb: float
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


# ----------------------------------------------------------------------------- the base
def _ctendo() -> list[str]:
    return [sys.executable, "-m", "ctendo_cli.cli.main"]


def build_base(base: Path, *, log=print) -> Path:
    """The good inputs every case starts from, in ``base`` (made once; reused when complete):
    a small phantom run through the pipeline, two X-ray frames, a short closed-loop run."""
    base = Path(base)
    if all((base / f).exists() for f in BASE_FILES):
        return base
    work = base / "work"
    steps = [
        ["phantom", "--seed", "3", "--out-dir", f"{work}/phantom"],
        ["segment-ct", f"{work}/phantom/ct", "--landmarks", f"{work}/phantom/landmarks.mrk.json",
         "--out-dir", f"{work}/segment"],
        ["plan", f"{work}/segment/cavity.npz", "--landmarks", f"{work}/phantom/landmarks.mrk.json",
         "--out", f"{work}/plan/path.json"],
        ["simulate", "markers", "--path", f"{work}/plan/path.json", "--out", f"{work}/register/markers.json"],
        ["register", f"{work}/register/markers.json", "--path", f"{work}/plan/path.json",
         "--out-dir", f"{work}/register"],
        ["simulate", "calib-data", "--n-cycles", "1", "--out", f"{work}/calib/calib-data.npz"],
        ["calibrate", f"{work}/calib/calib-data.npz", "--out", f"{work}/calib/calibration.json"],
        ["simulate", "image-points", "--path", f"{work}/plan/path.json", "--out",
         f"{work}/calib/image-points.json"],
        ["calibrate", "image-map", f"{work}/calib/image-points.json", "--out", f"{work}/calib/image_map.json"],
        ["simulate", "xray", "--ct", f"{work}/phantom/ct", "--path", f"{work}/plan/path.json",
         "--n-frames", "2", "--no-png", "--out-dir", f"{work}/xray"],
        ["run-control", "--path", f"{work}/plan/path.json", "--cavity", f"{work}/segment/cavity.npz",
         "--frames", f"{work}/register/frames.json", "--calibration", f"{work}/calib/calibration.json",
         "--feedback", "kinematic", "--max-time", "3", "--out-dir", f"{work}/run"],
    ]
    for argv in steps:
        if log:
            log("base: ctendo " + " ".join(argv[:2]))
        r = subprocess.run(_ctendo() + ["--quiet", *argv], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"building the bad-input base failed at {argv[:2]}: {r.stderr.strip()}")
    copies = {"ct": "phantom/ct", "landmarks.mrk.json": "phantom/landmarks.mrk.json",
              "cavity.npz": "segment/cavity.npz", "path.json": "plan/path.json",
              "markers.json": "register/markers.json", "frames.json": "register/frames.json",
              "calib-data.npz": "calib/calib-data.npz", "calibration.json": "calib/calibration.json",
              "image-points.json": "calib/image-points.json", "image_map.json": "calib/image_map.json",
              "xray.npz": "xray/frames.npz", "run.npz": "run/run.npz", "run.json": "run/run.json"}
    for name, rel in copies.items():
        src = work / rel
        if src.is_dir():
            shutil.copytree(src, base / name, dirs_exist_ok=True)
        else:
            shutil.copy2(src, base / name)
    return base


# ----------------------------------------------------------------------------- running
def _snapshot(folder: Path) -> dict[str, str]:
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_dir():
            out[rel + "/"] = "dir"
        elif p.is_file():
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[rel] = "other"
    return out


def prepare_case(case: Case, base: Path, folder: Path) -> Path:
    """The case folder with copies of the base files ``case.uses``, broken by ``prepare``."""
    d = (Path(folder) / case.name.replace("/", "__")).resolve()
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    for f in case.uses:
        src = Path(base).resolve() / f
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, d / f)
    if case.prepare is not None:
        case.prepare(d)
    return d


# Runs argv[2:] as a child, writes the child's peak RSS (kB) to argv[1], exits with its code.
_LAUNCH = """
import os, sys
pid = os.fork()
if pid == 0:
    os.execv(sys.argv[2], sys.argv[2:])
_, status, usage = os.wait4(pid, 0)
with open(sys.argv[1], "w") as fh:
    fh.write(str(usage.ru_maxrss))
code = os.waitstatus_to_exitcode(status)
sys.exit(code if code >= 0 else 128 - code)
"""


def run_case(case: Case, base: Path, folder: Path, *, timeout_s: float = 60.0) -> Outcome:
    """Run one case in its own process and check the contract (see the module docstring)."""
    d = prepare_case(case, base, folder)
    before = _snapshot(d)
    argv = [a.replace("{c}", str(d)) for a in case.argv]
    env = {**os.environ, "COLUMNS": "80"}
    import signal
    import tempfile

    with tempfile.TemporaryFile() as err_file, tempfile.NamedTemporaryFile("r") as rss_file:
        t0 = time.perf_counter()
        # through a minimal launcher: a child's peak RSS counts the memory of the process it
        # was forked from, so fork from one that holds almost none (not from this process)
        proc = subprocess.Popen([sys.executable, "-S", "-c", _LAUNCH, rss_file.name, *_ctendo(), *argv],
                                stdout=subprocess.DEVNULL, stderr=err_file, cwd=d, env=env,
                                start_new_session=True)
        try:
            proc.wait(timeout=timeout_s)
            timed_out = False
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            timed_out = True
        seconds = time.perf_counter() - t0
        text_rss = rss_file.read().strip()
        rss_mb = float(text_rss) / 1024.0 if text_rss else float("nan")  # kB on Linux
        err_file.seek(0)
        err = err_file.read()
    text = err.decode("utf-8", "replace")
    out = Outcome(case.name, proc.returncode, text, seconds, rss_mb)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if timed_out:
        out.problems.append(f"still running after {timeout_s:.0f} s")
    if proc.returncode not in (1, 2):
        out.problems.append(f"exit {proc.returncode}")
    if "Traceback" in text:
        out.problems.append("traceback")
    if len(lines) != 1:
        out.problems.append(f"{len(lines)} lines on stderr")
    elif case.names and not any(n in lines[0] for n in case.names):
        out.problems.append(f"names none of {list(case.names)}")
    after = _snapshot(d)
    if after != before:
        changed = sorted(set(after.items()) ^ set(before.items()))
        out.problems.append(f"wrote or changed {sorted({k for k, _ in changed})[:3]}")
    if seconds > MAX_SECONDS:
        out.problems.append(f"{seconds:.1f} s")
    if rss_mb > MAX_RSS_MB:
        out.problems.append(f"{rss_mb:.0f} MB")
    return out


def run_corpus(cases: list[Case], base: Path, folder: Path, *, log=print) -> list[Outcome]:
    """Every case in turn (one ``ctendo`` process each, its peak memory its own)."""
    outs = []
    for c in cases:
        o = run_case(c, base, folder)
        outs.append(o)
        if log:
            first = o.stderr.strip().splitlines()[:1]
            log(f"{'ok ' if o.ok else 'BAD'} {o.name:<48} exit {o.code} {o.seconds:4.1f} s "
                f"{o.rss_mb:5.0f} MB  {'; '.join(o.problems) if o.problems else (first[0][:90] if first else '')}")
    return outs


def summary(outs: list[Outcome]) -> str:
    n_ok = sum(o.ok for o in outs)
    worst_s = max((o.seconds for o in outs), default=0.0)
    worst_mb = max((o.rss_mb for o in outs), default=0.0)
    return (f"{n_ok}/{len(outs)} cases hold the contract ({100.0 * n_ok / max(len(outs), 1):.1f} %); "
            f"slowest {worst_s:.1f} s, largest {worst_mb:.0f} MB")


# ----------------------------------------------------------------------------- helpers for cases
def edit_json(rel: str, fn: Callable[[dict], None]) -> Callable[[Path], None]:
    def prep(d: Path) -> None:
        p = d / rel
        doc = json.loads(p.read_text())
        fn(doc)
        p.write_text(json.dumps(doc))
    return prep


def write_text(rel: str, text: str | bytes) -> Callable[[Path], None]:
    def prep(d: Path) -> None:
        p = d / rel
        if p.is_dir():
            shutil.rmtree(p)
        p.parent.mkdir(parents=True, exist_ok=True)
        (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    return prep


def truncate(rel: str, fraction: float = 0.5) -> Callable[[Path], None]:
    def prep(d: Path) -> None:
        p = d / rel
        b = p.read_bytes()
        p.write_bytes(b[: int(len(b) * fraction)])
    return prep


def remove(rel: str) -> Callable[[Path], None]:
    def prep(d: Path) -> None:
        p = d / rel
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    return prep


def make_dir(rel: str) -> Callable[[Path], None]:
    def prep(d: Path) -> None:
        (d / rel).mkdir(parents=True, exist_ok=True)
        (d / rel / "keep.txt").write_text("a folder in the way of an output\n")
    return prep


def edit_npz(rel: str, fn: Callable[[dict], None]) -> Callable[[Path], None]:
    """Rewrite an NPZ with ``fn(arrays)`` applied (``__meta__`` included as a 0-d string)."""
    def prep(d: Path) -> None:
        p = d / rel
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        fn(arrays)
        with open(p, "wb") as fh:
            np.savez(fh, **arrays)
    return prep


def both(*preps: Callable[[Path], None]) -> Callable[[Path], None]:
    def prep(d: Path) -> None:
        for f in preps:
            f(d)
    return prep
