"""`softnash power` on a real dask scheduler with two workers gives the local run's power.json."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")

DASK = str(Path(sys.executable).with_name("dask"))
ARGS = ["--participants", "4,6", "--studies", "6", "--seed", "5"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 20
    for p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (random ports), torn down afterwards."""
    if not Path(DASK).exists():
        pytest.skip("the dask command is not installed")
    log = tmp_path_factory.mktemp("dask")
    _warm_cache()
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                      stdout=open(log / "scheduler.log", "w"), stderr=subprocess.STDOUT,
                                      start_new_session=True))
        for i in range(2):
            procs.append(subprocess.Popen([DASK, "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}",
                                           "--local-directory", str(log / f"w{i}")],
                                          stdout=open(log / f"worker{i}.log", "w"), stderr=subprocess.STDOUT,
                                          start_new_session=True))
        client = distributed.Client(address, timeout="60s")
        try:
            client.wait_for_workers(2, timeout=90)
        finally:
            client.close()
        yield address
    finally:
        _stop(procs)


def _warm_cache() -> None:
    """Compile (or load) the fast path's kernel for quick.yaml here, so the workers find it in the cache."""
    from softnash_study.simulator.fastpath import simulate_metrics
    from softnash_study.config.protocol import load_protocol
    from softnash_study.simulator.batch import TrialSpec
    from softnash_study.simulator.power import BATCH_TRIALS

    p = load_protocol("protocols/quick.yaml").protocol
    simulate_metrics(p, [TrialSpec("P01", 1, i + 1, m, 10 + i) for i, m in enumerate(p.mode_names)], n_samples=300,
                     batch=BATCH_TRIALS)  # a smaller batch than power's, with power's compiled signature


def _power(out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "softnash_study", "power", "protocols/quick.yaml", *ARGS, "--out", str(out), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


def test_power_json_through_a_scheduler_equals_the_local_run(scheduler, tmp_path):
    remote = _power(tmp_path / "remote", "--scheduler", scheduler)
    assert remote.returncode == 0, remote.stderr
    local = _power(tmp_path / "local", "--workers", "1")
    assert local.returncode == 0, local.stderr
    a = (tmp_path / "remote" / "power.json").read_text()
    b = (tmp_path / "local" / "power.json").read_text()
    assert a == b
    doc = json.loads(a)
    assert doc["participants"] == [4, 6] and doc["studies"] == 6
    assert all(len(c["by_n"]) == 2 for c in doc["contrasts"])
    # not a file of zeros: the power of NONE vs CLASSIC on RMS (a huge difference) is 1, others differ
    powers = {c["label"]: c["by_n"][1]["mixed"]["power"] for c in doc["contrasts"]}
    assert powers["rms_mm: NONE vs CLASSIC"] == 1.0
    assert len(set(powers.values())) > 1
    for ext in ("csv", "pdf", "svg", "png"):
        assert (tmp_path / "remote" / f"power.{ext}").stat().st_size > 0


def test_workers_load_the_compiled_kernels_from_the_numba_cache(scheduler):
    """After a run, each worker's kernel was loaded from the on-disk cache, not compiled."""
    client = distributed.Client(scheduler, timeout="30s")
    try:
        def stats():
            from softnash_study.simulator.lanes import lanes_kernel

            s = lanes_kernel.stats
            return {"hits": sum(s.cache_hits.values()), "misses": sum(s.cache_misses.values())}

        info = client.run(stats)
    finally:
        client.close()
    assert len(info) == 2
    for v in info.values():
        assert v["hits"] >= 1 and v["misses"] == 0, info


def test_an_unreachable_scheduler_is_one_error_line(tmp_path):
    r = _power(tmp_path / "x", "--scheduler", f"tcp://127.0.0.1:{_free_port()}")
    assert r.returncode == 2
    assert r.stderr.startswith("Error: --scheduler: cannot connect") and r.stderr.count("\n") == 1, r.stderr
