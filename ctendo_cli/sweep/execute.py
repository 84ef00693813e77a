"""Running a sweep's cases: serially in this process, or on a Dask cluster.

Each case runs the ``ctendo`` commands it consists of through a *stage runner* (argument
list -> exit code and stderr; the CLI passes its in-process entry, so a case runs exactly the
commands a user would). A case that fails is recorded with its error and does not stop the
others; a case whose dependency failed is recorded as such without running. On Dask a worker
that dies mid-case is replaced by its nanny and the scheduler runs the case again elsewhere:
stages skip outputs that exist (each is written all or nothing), so the re-run redoes only
the interrupted stage.
"""

from __future__ import annotations

import shutil
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from ctendo_cli.evaluation import control_eval as ce
from ctendo_cli.sweep.cases import Case, case_key, read_record, write_record
from ctendo_cli.sweep.spec import SweepSpec


def _pre(spec: SweepSpec) -> list[str]:
    return ["--quiet"] + (["--config", spec.config] if spec.config else [])


def _scan_row(folder: Path) -> dict:
    import json

    seg = json.loads((folder / "segment/segment.json").read_text())
    path = json.loads((folder / "plan/path.json").read_text())
    row = {"cavity_ml": seg["volumes_ml"].get("cavity"),
           "path_length_mm": path.get("length_mm"), "min_clearance_mm": path.get("min_clearance_mm")}
    lm = folder / "landmarks/landmarks.json"
    if lm.is_file():
        rep = json.loads(lm.read_text())
        row["ostium_diameter_mm"] = rep.get("ostium_diameter_mm")
        row["landmark_confidence"] = rep.get("confidence")
    return row


def _run(case: Case, folder: Path, spec: SweepSpec, runner: ce.StageRunner) -> dict:
    """The stages of one case; returns its figures (``row``)."""
    pre = _pre(spec)
    if case.kind == "phantom":
        ce.run_stages(ce.pipeline_steps(folder, case.params["seed"], phantom_args=spec.phantom_args),
                      runner, pre=pre)
        return {"seed": case.params["seed"]}
    if case.kind == "run":
        d = folder.parent
        p = case.params
        name = ce.run_name(p["config"], p["detector"])
        extra = ["--max-time", str(spec.max_time_s)] if spec.max_time_s else []
        args = ce.run_args(d, name, p["noise_seed"], p["flags"], detector=p["detector"],
                           solver=spec.solver, extra=extra)
        ce.run_stages([(ce.run_folder(d, name, p["noise_seed"]) / "run.json", args)], runner, pre=pre)
        row = {"seed": p["seed"], "noise_seed": p["noise_seed"], "config": p["config"]}
        if p["detector"] is not None:
            row["detector"] = p["detector"]
        return {**row, **ce.run_row(d, name, p["noise_seed"])}
    # a scan of a cohort
    ct, lm = case.params["ct"], case.params["landmarks"]
    steps = [(folder / "segment/cavity.npz",
              ["segment-ct", ct, *(["--landmarks", lm] if lm else []), "--out-dir", str(folder / "segment")])]
    if lm is None:
        lm = str(folder / "landmarks/landmarks.mrk.json")
        steps.append((Path(lm), ["landmarks", str(folder / "segment/cavity.npz"), "--side", spec.side,
                                 "--out", lm]))
    steps.append((folder / "plan/path.json", ["plan", str(folder / "segment/cavity.npz"), "--landmarks",
                                              lm, "--out", str(folder / "plan/path.json")]))
    ce.run_stages(steps, runner, pre=pre)
    return {"scan": case.id[len("scan-"):], "landmarks": "given" if case.params["landmarks"] else "proposed",
            **_scan_row(folder)}


def execute_case(case: Case, out_dir: str, spec: SweepSpec, key: str, runner: ce.StageRunner,
                 dependency: dict | None = None) -> dict:
    """Run one case (unless its record says it is done with ``key``) and return its record:
    ``id``, ``key``, ``status`` (ok | failed), ``row`` or ``error``, ``wall_s``, ``skipped``."""
    folder = Path(out_dir) / "cases" / case.id
    old = read_record(folder)
    if old is not None and old.get("key") == key and old.get("status") == "ok":
        return {**old, "skipped": True}
    if dependency is not None and dependency.get("status") != "ok":
        rec = {"id": case.id, "key": key, "params": case.params, "status": "failed",
               "skipped": False, "wall_s": 0.0,
               "error": f"{case.depends} failed: {dependency.get('error', '')}"}
        write_record(folder, rec)
        return rec
    if old is not None and old.get("key") != key:
        # made with other inputs or settings: start the case afresh (a phantom's runs follow:
        # their keys hold its key)
        shutil.rmtree(folder, ignore_errors=True)
    t0 = time.perf_counter()
    try:
        rec: dict[str, Any] = {"id": case.id, "key": key, "params": case.params, "status": "ok",
                               "row": _run(case, folder, spec, runner)}
    except ce.StageFailed as exc:
        rec = {"id": case.id, "key": key, "params": case.params, "status": "failed", "error": str(exc)}
    except Exception as exc:  # a bug in a stage: recorded, the other cases go on
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        rec = {"id": case.id, "key": key, "params": case.params, "status": "failed",
               "error": f"internal error: {last}"}
    rec["wall_s"] = time.perf_counter() - t0
    rec["skipped"] = False
    write_record(folder, rec)
    return rec


def _keys(cases: list[Case], digest: str) -> dict[str, str]:
    keys: dict[str, str] = {}
    for c in cases:  # dependencies come first
        keys[c.id] = case_key(c, digest, keys.get(c.depends) if c.depends else None)
    return keys


def run_serial(cases: list[Case], out_dir: Path, spec: SweepSpec, digest: str, runner: ce.StageRunner,
               on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Every case in order, in this process."""
    keys = _keys(cases, digest)
    done: dict[str, dict] = {}
    for c in cases:
        done[c.id] = execute_case(c, str(out_dir), spec, keys[c.id], runner,
                                  done.get(c.depends) if c.depends else None)
        if on_done:
            on_done(done[c.id])
    return [done[c.id] for c in cases]


def run_dask(cases: list[Case], out_dir: Path, spec: SweepSpec, digest: str, runner: ce.StageRunner, *,
             client, on_done: Callable[[dict], None] | None = None) -> list[dict]:
    """Every case as a Dask task on ``client`` (a run waits for its phantom's task)."""
    from distributed import as_completed

    keys = _keys(cases, digest)
    futures = {}
    for c in cases:
        dep = futures.get(c.depends) if c.depends else None
        futures[c.id] = client.submit(execute_case, c, str(out_dir), spec, keys[c.id], runner, dep,
                                      key=f"{c.id.replace('/', ':')}-{keys[c.id][:12]}", pure=False,
                                      retries=1)
    by_key = {f.key: cid for cid, f in futures.items()}
    done: dict[str, dict] = {}
    for fut in as_completed(list(futures.values())):
        cid = by_key[fut.key]
        try:
            done[cid] = fut.result()
        except Exception as exc:  # the task itself was lost (e.g. killed workers past retries)
            params = next(c.params for c in cases if c.id == cid)
            done[cid] = {"id": cid, "key": keys[cid], "params": params, "status": "failed",
                         "skipped": False, "wall_s": 0.0,
                         "error": f"task lost: {exc.__class__.__name__}: {exc}"}
        if on_done:
            on_done(done[cid])
    return [done[c.id] for c in cases]
