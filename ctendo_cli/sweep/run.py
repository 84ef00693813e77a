"""``run_sweep``: a sweep file's cases on a scheduler, then its summary.

Schedulers: ``none`` (serial, in this process: for debugging), ``local`` (a Dask
``LocalCluster`` of ``workers`` processes, one thread each: the stages hold process-wide
settings, and each uses a core), or the address of a running Dask scheduler
(``tcp://host:8786``; see the README for SLURM/PBS through dask-jobqueue).
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Callable

from ctendo_cli.errors import CtendoError
from ctendo_cli.evaluation.control_eval import StageRunner
from ctendo_cli.sweep import CONNECT_TIMEOUT_S
from ctendo_cli.sweep.cases import expand, settings_digest
from ctendo_cli.sweep.execute import run_dask, run_serial
from ctendo_cli.sweep.spec import SweepSpec
from ctendo_cli.sweep.summary import summarise, write_summary


def worker_environ() -> dict[str, str]:
    """Environment of the worker processes: one thread per numeric library (a worker is one
    core's share), and this process's malloc trim threshold, not Dask's fixed 64 KiB one,
    which turns off glibc's adaptive threshold and makes the stages' many small arrays cost
    page faults (about 10 % of a closed-loop run's CPU time here)."""
    env = {k: "1" for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    if "MALLOC_TRIM_THRESHOLD_" in os.environ:
        env["MALLOC_TRIM_THRESHOLD_"] = os.environ["MALLOC_TRIM_THRESHOLD_"]
    return env


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` single-threaded worker processes (quiet logs)."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": worker_environ()}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            silence_logs=logging.ERROR, dashboard_address=":0")


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, runner: StageRunner, scheduler: str = "local",
              workers: int | None = None, log: Callable[[str], None] | None = None,
              on_start: Callable[[int], None] | None = None,
              on_done: Callable[[dict], None] | None = None,
              connect_timeout_s: float = CONNECT_TIMEOUT_S) -> dict:
    """Run every case of ``spec`` into ``out_dir/cases/`` and write the summary; returns it
    (with ``wall_s`` and ``scheduler``). ``connect_timeout_s``: how long to wait for a Dask
    scheduler to answer before giving up."""
    log = log or (lambda m: None)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CtendoError("the sweep's output folder name is taken by a file", out)
    cases = expand(spec)
    if not cases:
        raise CtendoError("the sweep has no cases (an empty ct_dir?)")
    digest = settings_digest(spec)
    if on_start:
        on_start(len(cases))
    t0 = time.perf_counter()
    if scheduler == "none":
        out.mkdir(parents=True, exist_ok=True)
        records = run_serial(cases, out, spec, digest, runner, on_done)
        where = "serial"
    else:
        from distributed import Client

        n = workers or os.cpu_count() or 1
        cluster = local_cluster(n) if scheduler == "local" else None
        try:
            try:
                client = Client(cluster if cluster is not None else scheduler, timeout=f"{connect_timeout_s:g}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise CtendoError(f"cannot reach the Dask scheduler at {scheduler} within {connect_timeout_s:g} s "
                                  f"(--connect-timeout): {exc}") from None
            with client:
                out.mkdir(parents=True, exist_ok=True)  # only once the scheduler answers
                if client.dashboard_link:
                    log(f"Dask dashboard: {client.dashboard_link}")
                where = (f"LocalCluster of {n} workers" if cluster is not None
                         else f"Dask scheduler {scheduler}")
                log(f"{len(cases)} cases on {where}")
                records = run_dask(cases, out, spec, digest, runner, client=client, on_done=on_done)
        finally:
            if cluster is not None:
                cluster.close()
    s = summarise(spec, records)
    s["wall_s"] = time.perf_counter() - t0
    s["scheduler"] = where
    write_summary(s, out)
    return s
