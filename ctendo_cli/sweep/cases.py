"""The cases of a sweep, their folders and the keys that tell a finished case from a stale one.

Case ids are folder names under ``DIR/cases/``: ``phantom-<seed>`` (the stages run-control
needs), ``phantom-<seed>/run-<config>-seed-<noise>`` (one closed-loop run, beside its
phantom's artifacts), ``scan-<name>`` (one CT of a cohort). A case's *key* is the sha256 of
its parameters (for a scan, a fingerprint of its CT and landmarks files), the sweep's
settings that reach its stages, the text of every
``configs/*.toml`` and of the user's config file, and the ctendo version: a case whose
``case.json`` holds its key and ``"status": "ok"`` is done and is not run again.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ctendo_cli.sweep.spec import SweepSpec

RECORD = "case.json"


@dataclass(frozen=True)
class Case:
    """One unit of work: ``kind`` phantom | run | scan, its parameters and the case it needs."""

    id: str
    kind: str
    params: dict[str, Any] = field(hash=False, compare=False)
    depends: str | None = None


def _configs_text() -> str:
    from ctendo_cli.config import CONFIG_DIR

    return "".join(f"{p.name}\n{p.read_text()}" for p in sorted(Path(CONFIG_DIR).glob("*.toml")))


def settings_digest(spec: SweepSpec) -> str:
    """sha256 of what every case's stages read besides their parameters."""
    from ctendo_cli import __version__

    user = Path(spec.config).read_text() if spec.config else ""
    blob = json.dumps({"version": __version__, "solver": spec.solver, "max_time_s": spec.max_time_s,
                       "phantom_args": spec.phantom_args, "side": spec.side,
                       "configs": _configs_text(), "user_config": user}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def case_key(case: Case, digest: str, dep_key: str | None = None) -> str:
    blob = json.dumps({"id": case.id, "params": case.params, "settings": digest, "dep": dep_key},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _scan_name(p: Path) -> str:
    stem = p.name[: -len(".nii.gz")] if p.name.endswith(".nii.gz") else p.stem if p.is_file() else p.name
    return re.sub(r"[^A-Za-z0-9._-]+", "_", stem) or "scan"


def scan_inputs(ct_dir: Path) -> list[tuple[str, Path, Path | None]]:
    """``(name, CT, landmarks or None)`` of every scan of a cohort folder, sorted by name."""
    out = []
    for p in sorted(Path(ct_dir).iterdir()):
        if p.name.startswith("."):
            continue
        if p.is_dir():
            ct = p / "ct" if (p / "ct").is_dir() else p
            lm = p / "landmarks.mrk.json"
        elif p.name.endswith((".nii", ".nii.gz")):
            ct = p
            lm = p.with_name(_scan_name(p) + ".mrk.json")
        else:
            continue
        out.append((_scan_name(p), ct, lm if lm.is_file() else None))
    return out


def fingerprint(path: Path | None) -> str | None:
    """sha256 of the names, sizes and modification times of a file or of a folder's files: a
    changed input changes its case's key (without reading a whole CT at every start)."""
    if path is None:
        return None
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        h.update(f"{f.relative_to(path) if path.is_dir() else f.name}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def expand(spec: SweepSpec) -> list[Case]:
    """Every case of ``spec``, dependencies first."""
    if spec.kind == "cohort":
        return [Case(f"scan-{name}", "scan", {"ct": str(ct), "landmarks": str(lm) if lm else None,
                                              "inputs": [fingerprint(ct), fingerprint(lm)]})
                for name, ct, lm in scan_inputs(Path(spec.ct_dir))]
    cases: list[Case] = []
    for s in spec.phantom_seeds:
        cases.append(Case(f"phantom-{s}", "phantom", {"seed": s}))
    for s in spec.phantom_seeds:
        for n in (spec.noise_seeds if spec.noise_seeds is not None else [s]):
            for c in spec.configs:
                for det in spec.detectors or [None]:
                    name = c if det is None else f"{c}-{det}"
                    cases.append(Case(f"phantom-{s}/run-{name}-seed-{n}", "run",
                                      {"seed": s, "noise_seed": n, "config": c, "detector": det,
                                       "flags": spec.config_flags(c)}, depends=f"phantom-{s}"))
    return cases


def read_record(folder: Path) -> dict | None:
    """A case folder's ``case.json``, or None (missing or unreadable: the case is not done)."""
    try:
        return json.loads((folder / RECORD).read_text())
    except (OSError, ValueError):
        return None


def json_safe(obj: Any) -> Any:
    """JSON-ready values with every non-finite float as None (JSON has no NaN)."""
    import math

    from ctendo_cli.io.artifacts import to_jsonable

    obj = to_jsonable(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_safe(v) for v in obj]
    return obj


def write_record(folder: Path, record: dict) -> None:
    from ctendo_cli.io.artifacts import atomic_path

    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / RECORD) as tmp:
        tmp.write_text(json.dumps(json_safe(record), indent=2, allow_nan=False) + "\n")
