"""The Dask cluster that ``softnash power`` and ``softnash calibrate`` run their simulations on.

Either the cluster whose scheduler is at ``scheduler`` (``tcp://host:8786``), or a new
``LocalCluster`` of ``workers`` single-threaded worker processes (0: one per core).  Every
worker must run this package's version: a task's result depends only on its arguments and the
code, so the same version gives the same numbers on any number of workers.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import warnings
from contextlib import contextmanager
from typing import Optional

from softnash_study import __version__
from softnash_study.errors import InputError, SoftNashError


class MissingDaskExtra(SoftNashError, ImportError):
    exit_code = 1


def worker_info() -> dict:
    """What a worker runs (checked before any task is sent): the package version, BLAS threads and malloc trimming."""
    return {"version": __version__, "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "malloc_trim_threshold": os.environ.get("MALLOC_TRIM_THRESHOLD_")}


def dask_client(scheduler: Optional[str], workers: int, *, command: str):
    """``(client, cluster)``: a client of ``scheduler``, or of a new LocalCluster (``cluster`` is then not None)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise MissingDaskExtra(f"softnash {command} needs the 'power' extra (dask, distributed) for a cluster; "
                               "install it with: pip install 'softnash-study[power]'") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler: cannot connect to {scheduler} ({exc})") from None
    import dask

    n = workers or os.cpu_count() or 1
    with warnings.catch_warnings(), _ctrl_c_for_the_driver_only(), dask.config.set(
            {"distributed.nanny.pre-spawn-environ": worker_environ(), **WORKER_CONFIG}):
        # its status HTTP server moves to a free port when 8787 is taken: fine
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.CRITICAL)  # task errors reach us through the futures
    return Client(cluster), cluster


#: glibc malloc settings of the local workers: arrays up to 64 MiB come from the heap, and the heap is not handed
#: back to the system before 256 MiB are free (man 3 mallopt, M_MMAP_THRESHOLD and M_TRIM_THRESHOLD)
WORKER_MALLOC = {"MALLOC_MMAP_THRESHOLD_": str(64 << 20), "MALLOC_TRIM_THRESHOLD_": str(256 << 20)}


#: dask settings of the local workers: no statistical profiler (it samples the task thread's stack every 10 ms
#: for the dashboard, which is off here)
WORKER_CONFIG = {"distributed.worker.profile.enabled": False}


def worker_environ() -> dict:
    """The environment dask gives its worker processes (single-threaded BLAS), with :data:`WORKER_MALLOC`.

    dask sets ``MALLOC_TRIM_THRESHOLD_`` to 64 KiB so that a long-lived worker hands freed memory back to the
    system at once.  A simulated study allocates and frees a few hundred MB of short-lived arrays; with that
    setting each is page-faulted in again (136 thousand page faults a study; 31 thousand with glibc's
    defaults, 300 with these) and a study takes about 25 % longer.  These workers live for one analysis and
    hold a few hundred MB, so they keep their memory for reuse instead."""
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    env.update(WORKER_MALLOC)
    return env


@contextmanager
def _ctrl_c_for_the_driver_only():
    """Start the local workers with SIGINT ignored (a child process inherits an ignored signal, and Python then
    installs no KeyboardInterrupt handler of its own).  Ctrl-C at a terminal signals the whole foreground process
    group: the driver saves what is done, says so in one line and closes the cluster; workers that took the signal
    too would each print a traceback on the way out.  The driver's own handler is restored at once."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def check_workers(client, scheduler: Optional[str]) -> int:
    """The number of workers, after checking that each runs this version (one-line errors otherwise)."""
    info = client.run(worker_info)
    if not info:
        raise InputError(f"--scheduler: {scheduler} has no workers")
    for addr, wi in info.items():
        if wi["version"] != __version__:
            raise InputError(f"--scheduler: worker {addr} runs softnash-study {wi['version']}, this is "
                             f"{__version__}; install the same version on every worker")
    return len(info)


def close(client, cluster) -> None:
    client.close()
    if cluster is not None:
        cluster.close()
