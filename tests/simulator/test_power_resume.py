"""`softnash power` killed mid-run continues from its saved chunks; arguments are checked; bad input is one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

ARGS = ["--participants", "4,6", "--studies", "40", "--seed", "3"]


def _cmd(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "softnash_study", "power", "protocols/quick.yaml", *args, "--out", str(out)]


def _run(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(_cmd(out, *args), capture_output=True, text=True, timeout=900)


def test_killed_run_continues_from_its_chunks_and_ends_as_an_uninterrupted_run(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cmd(out, *ARGS, "--workers", "2"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and len(list((out / "chunks").glob("*.json"))) < 3:
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its local workers, mid-run
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)
    saved = {p.name: p.stat().st_mtime_ns for p in (out / "chunks").glob("*.json")}
    assert 3 <= len(saved) < 40 and not (out / "power.json").exists()
    for p in (out / "chunks").glob("*.json"):  # every saved chunk is whole (atomic writes)
        json.loads(p.read_text())

    again = _run(out, *ARGS, "--workers", "2")
    assert again.returncode == 0, again.stderr
    assert f"continuing: {2 * len(saved)} of 80 studies already saved" in again.stderr
    assert f"({80 - 2 * len(saved)} simulated now" in again.stdout
    for name, mtime in saved.items():  # not recomputed
        assert (out / "chunks" / name).stat().st_mtime_ns == mtime
    whole = _run(tmp_path / "whole", *ARGS, "--workers", "1")
    assert whole.returncode == 0, whole.stderr
    assert (out / "power.json").read_text() == (tmp_path / "whole" / "power.json").read_text()

    # a rerun with other arguments is refused, nothing changes
    before = (out / "power.json").read_text()
    other = _run(out, "--participants", "4,6", "--studies", "50", "--seed", "3")
    assert other.returncode == 2
    assert other.stderr.startswith("Error: --out:") and "studies: saved 40, now 50" in other.stderr
    assert other.stderr.count("\n") == 1
    assert (out / "power.json").read_text() == before


def _wait_for_chunks(proc, out: Path, count: int) -> None:
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and len(list((out / "chunks").glob("*.json"))) < count:
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)


def test_ctrl_c_at_a_terminal_is_one_line_and_the_rerun_continues(tmp_path):
    """Ctrl-C at a terminal signals the whole foreground process group, the local dask workers too: the
    driver says in one line what is saved; no worker prints a traceback; a rerun continues."""
    out = tmp_path / "o"
    proc = subprocess.Popen(_cmd(out, *ARGS, "--workers", "2"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # its own process group, as a terminal's foreground job
    try:
        _wait_for_chunks(proc, out, 2)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(30)
    err = err.decode()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("Error: interrupted: ") and last.endswith("run the same command again to continue"), err
    saved = 2 * len(list((out / "chunks").glob("*.json")))  # 2 studies per chunk
    assert f"Error: interrupted: {saved} studies are saved in {out}" in last
    again = subprocess.Popen(_cmd(out, *ARGS, "--workers", "1"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             start_new_session=True)
    try:
        line = again.stderr.readline().decode()
        assert line.startswith(f"continuing: {saved} of 80 studies already saved"), line
    finally:
        os.killpg(again.pid, signal.SIGKILL)
        again.wait(30)


@pytest.mark.parametrize("args,message", [
    (["--participants", "4,x"], "Error: --participants: expected comma-separated integers"),
    (["--participants", "1,4"], "Error: --participants: every sample size must be an integer >= 2"),
    (["--participants", "4,4"], "Error: --participants: sample sizes must be distinct"),
    (["--participants", "4", "--studies", "0"], "Error: --studies: must be between 1 and"),
    (["--participants", "4", "--alpha", "1.5"], "Error: --alpha: must lie in (0, 1)"),
])
def test_bad_options_are_one_error_line(tmp_path, args, message):
    r = _run(tmp_path / "o", *args)
    assert r.returncode == 2
    assert r.stderr.startswith(message) and r.stderr.count("\n") == 1, r.stderr
    assert not (tmp_path / "o").exists()


def test_a_folder_with_other_content_is_refused(tmp_path):
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "notes.txt").write_text("mine")
    r = _run(tmp_path / "o", "--participants", "4", "--studies", "2")
    assert r.returncode == 2 and "is not empty and holds no power analysis" in r.stderr
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["notes.txt"]


def test_results_of_an_earlier_simulator_model_are_not_continued(tmp_path):
    """A folder saved by an earlier simulator model revision (its args have no or another
    simulator_model) is refused, so a resume never mixes the numbers of two models."""
    from softnash_study.config.protocol import load_protocol
    from softnash_study.simulator import MODEL_REVISION
    from softnash_study.simulator.power import run_power

    out = tmp_path / "o"
    run_power(load_protocol("protocols/quick.yaml"), participants=[4], studies=2, out_dir=out, seed=3, workers=1)
    args = json.loads((out / "power-args.json").read_text())
    assert args["simulator_model"] == MODEL_REVISION
    del args["simulator_model"]  # as the first release wrote it
    (out / "power-args.json").write_text(json.dumps(args))
    before = (out / "power.json").read_text()
    r = _run(out, "--participants", "4", "--studies", "2", "--seed", "3")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"simulator model revision 1, this is revision {MODEL_REVISION}" in r.stderr
    assert (out / "power.json").read_text() == before
