"""The README's two set-up commands, ``scripts/demo.sh`` and ``scripts/test.sh`` (and ``.ci/run``).

Their failure paths are run for real on a copy of the scripts, each with the one thing a
new user can lack: no ``python3``, a too-old one, a Python without ``ensurepip`` (Debian
without ``python3-venv``), one whose ``python3 -m venv`` fails half-way, no network to
the package index (an index on a closed loopback port). Each must end with one line
``Error: ...`` saying what to install or do, and leave no half-made ``.venv`` that a
second call would trip over.

The idempotence tests use a ``.venv`` made with ``--without-pip`` whose ``pip`` and
``pytest`` are recording stand-ins: the first call installs ``.[all]`` once, a second
call installs nothing until ``pyproject.toml`` changes, and the exit status of the
tests is passed through (``.ci/run`` included). Nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BASE_PYTHON = Path(os.path.realpath(sys._base_executable))
STDLIB = Path(os.__file__).resolve().parent
MM = f"{sys.version_info[0]}.{sys.version_info[1]}"

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX shell scripts")


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    """A checkout with just what the scripts read: scripts/, .ci/run, pyproject.toml."""
    r = tmp_path / "repo"
    shutil.copytree(ROOT / "scripts", r / "scripts")
    (r / ".ci").mkdir()
    shutil.copy2(ROOT / ".ci" / "run", r / ".ci" / "run")
    shutil.copy2(ROOT / "pyproject.toml", r / "pyproject.toml")
    return r


def no_python_path(tmp_path: Path) -> str:
    """A PATH with every program of this one except any python*."""
    d = tmp_path / "nopython-bin"
    d.mkdir()
    for entry in os.environ["PATH"].split(os.pathsep):
        if not os.path.isdir(entry):
            continue
        for name in os.listdir(entry):
            src = os.path.join(entry, name)
            if name.startswith("python") or (d / name).exists() or not os.access(src, os.X_OK):
                continue
            (d / name).symlink_to(src)
    return str(d)


# Whatever a test does, pip finds no package: its only index is a closed loopback port.
NO_INDEX = {"PIP_INDEX_URL": "http://127.0.0.1:9/", "PIP_CONFIG_FILE": os.devnull, "PIP_RETRIES": "1",
            "PIP_NO_CACHE_DIR": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"}


def run(repo: Path, script: str, path: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    e = {"PATH": path, "HOME": str(repo.parent), "LANG": "C.UTF-8", "PIP_REQUIRE_VIRTUALENV": "true",
         **NO_INDEX, **env}
    return subprocess.run([str(repo / script), *args], cwd=repo.parent, env=e, capture_output=True, text=True,
                          timeout=120)


def assert_one_error(res: subprocess.CompletedProcess, *needles: str) -> str:
    assert res.returncode != 0, res
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1, res.stderr
    assert res.stderr.rstrip("\n").splitlines()[-1] == errors[0], res.stderr
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


def python_dir(tmp_path: Path) -> Path:
    """A folder holding only ``python3``: this test run's real interpreter."""
    d = tmp_path / "python-bin"
    d.mkdir()
    (d / "python3").symlink_to(BASE_PYTHON)
    return d


def fake_prefix(tmp_path: Path, ensurepip: str) -> Path:
    """This Python installed a second time, its standard library with ``ensurepip``
    ``"missing"`` (as Debian and Ubuntu ship it without python3-venv) or ``"broken"``
    (importable, but ``python -m ensurepip`` fails, as without the pip wheel it installs)."""
    pfx = tmp_path / "pfx"
    (pfx / "bin").mkdir(parents=True)
    shutil.copy2(BASE_PYTHON, pfx / "bin" / f"python{MM}")
    (pfx / "bin" / "python3").symlink_to(f"python{MM}")
    lib = pfx / "lib" / f"python{MM}"
    lib.mkdir(parents=True)
    for entry in STDLIB.iterdir():
        if entry.name not in ("site-packages", "dist-packages", "ensurepip"):
            (lib / entry.name).symlink_to(entry)
    if ensurepip == "broken":
        (lib / "ensurepip").mkdir()
        (lib / "ensurepip" / "__init__.py").write_text("")
        (lib / "ensurepip" / "__main__.py").write_text("raise SystemExit('no pip wheel to install')\n")
    py = pfx / "bin" / "python3"
    got = subprocess.run([py, "-c", "import sys; print(sys.prefix)"], capture_output=True, text=True)
    assert got.stdout.strip() == str(pfx), got  # the copy runs on its own library
    return pfx


def test_min_python_is_pyprojects() -> None:
    req = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["requires-python"]
    m = re.search(r"^SOFTNASH_MIN_PYTHON=(\S+)", (ROOT / "scripts" / "venv.sh").read_text(), re.M)
    assert m and req == f">={m.group(1)}"


def test_no_python3(repo: Path, tmp_path: Path) -> None:
    path = no_python_path(tmp_path)
    for script in ("scripts/demo.sh", "scripts/test.sh", ".ci/run"):
        res = run(repo, script, path)
        assert_one_error(res, "python3 not found", "install Python 3.11 or newer", "apt install python3")
    assert not (repo / ".venv").exists()


def test_python_too_old(repo: Path, tmp_path: Path) -> None:
    shim = tmp_path / "old-bin"
    shim.mkdir()
    calls = tmp_path / "calls"
    (shim / "python3").write_text(f'#!/bin/sh\necho "$*" >> "{calls}"\necho 3.9.18\n')
    (shim / "python3").chmod(0o755)
    res = run(repo, "scripts/test.sh", f"{shim}:{os.environ['PATH']}")
    assert_one_error(res, "python3 is Python 3.9.18", "needs Python 3.11 or newer", "PYTHON=")
    assert not (repo / ".venv").exists()
    assert "-m venv" not in calls.read_text()


def test_no_ensurepip(repo: Path, tmp_path: Path) -> None:
    """Debian/Ubuntu without python3-venv: the venv module is there, ensurepip is not."""
    pfx = fake_prefix(tmp_path, "missing")
    assert subprocess.run([pfx / "bin" / "python3", "-c", "import venv"]).returncode == 0
    res = run(repo, "scripts/demo.sh", f"{pfx / 'bin'}:{os.environ['PATH']}")
    assert_one_error(res, "cannot create a virtual environment", f"sudo apt install python{MM}-venv")
    assert not (repo / ".venv").exists()


def test_venv_fails_halfway(repo: Path, tmp_path: Path) -> None:
    """``python3 -m venv`` that fails after making the folder (a broken ensurepip):
    the half-made .venv is removed, so the next call starts again instead of using it."""
    pfx = fake_prefix(tmp_path, "broken")
    res = run(repo, "scripts/test.sh", f"{pfx / 'bin'}:{os.environ['PATH']}")
    assert_one_error(res, "-m venv' failed", f"sudo apt install python{MM}-venv")
    assert not (repo / ".venv").exists()


def test_no_network(repo: Path, tmp_path: Path) -> None:
    """The package index unreachable (a closed loopback port, no other source of packages).
    One retry instead of pip's default five (with back-off, 8 s) prints the same warnings."""
    res = run(repo, "scripts/test.sh", f"{python_dir(tmp_path)}:{os.environ['PATH']}")
    assert_one_error(res, "could not reach the package index (http://127.0.0.1:9/)", "connect to the network")
    assert (repo / ".venv" / "bin" / "python").exists()  # kept: the next call only installs
    assert not (repo / ".venv" / ".softnash-setup").exists()
    assert "Connection refused" in (repo / ".venv" / "pip-install.log").read_text()


@pytest.fixture
def fake_venv(repo: Path, tmp_path: Path) -> Path:
    """A .venv whose pip, pytest and softnash only record how they were called."""
    subprocess.run([BASE_PYTHON, "-m", "venv", "--without-pip", repo / ".venv"], check=True)
    site = next((repo / ".venv" / "lib").glob("python*/site-packages"))
    calls = tmp_path / "calls.jsonl"
    rec = f"import json, sys\nwith open({str(calls)!r}, 'a') as f:\n    f.write(json.dumps([{{name!r}}] + sys.argv[1:]) + '\\n')\n"
    for name in ("pip", "pytest"):
        (site / name).mkdir()
        (site / name / "__init__.py").write_text("")
        code = rec.format(name=name) + ("import os\nsys.exit(int(os.environ.get('FAKE_PYTEST_RC', '0')))\n"
                                        if name == "pytest" else
                                        "import os, time\ntime.sleep(float(os.environ.get('FAKE_PIP_S', '0')))\n")
        (site / name / "__main__.py").write_text(code)
    sn = repo / ".venv" / "bin" / "softnash"
    sn.write_text(f"#!{repo / '.venv' / 'bin' / 'python'}\n" + rec.format(name="softnash"))
    sn.chmod(0o755)
    return calls


def calls_of(calls: Path) -> list[list[str]]:
    return [json.loads(ln) for ln in calls.read_text().splitlines()] if calls.exists() else []


def installs(calls: Path) -> list[list[str]]:
    return [c for c in calls_of(calls) if c[:2] == ["pip", "install"]]


def test_second_call_does_not_reinstall(repo: Path, tmp_path: Path, fake_venv: Path) -> None:
    path = no_python_path(tmp_path)  # an existing .venv needs no python3 on PATH
    dead = subprocess.Popen(["true"])
    dead.wait()
    (repo / ".venv-setup.lock").mkdir()  # left by a set-up that was killed
    (repo / ".venv-setup.lock" / "pid").write_text(f"{dead.pid}\n")

    res = run(repo, "scripts/test.sh", path, "-x", "tests/a b.py")
    assert res.returncode == 0, res.stderr
    assert installs(fake_venv) == [["pip", "install", "-e", ".[all]"]]
    assert calls_of(fake_venv)[-1] == ["pytest", "-x", "tests/a b.py"]
    assert not (repo / ".venv-setup.lock").exists()

    res = run(repo, "scripts/demo.sh", path)
    assert res.returncode == 0, res.stderr
    assert len(installs(fake_venv)) == 1 and "Installing" not in res.stderr
    assert run(repo, ".ci/run", path).returncode == 0
    assert len(installs(fake_venv)) == 1

    with open(repo / "pyproject.toml", "a") as f:
        f.write("# changed\n")
    assert run(repo, "scripts/test.sh", path).returncode == 0
    assert len(installs(fake_venv)) == 2

    assert run(repo, "scripts/test.sh", path).returncode == 0
    assert len(installs(fake_venv)) == 2

    moved = repo.rename(repo.parent / "moved")  # the editable install points at the old folder
    assert run(moved, "scripts/test.sh", path).returncode == 0
    assert len(installs(fake_venv)) == 3


def test_concurrent_setups_install_once(repo: Path, tmp_path: Path, fake_venv: Path) -> None:
    """scripts/demo.sh and scripts/test.sh started together: one installs, the other waits for it."""
    path = no_python_path(tmp_path)
    env = {"PATH": path, "HOME": str(tmp_path), "FAKE_PIP_S": "2", **NO_INDEX}
    procs = [subprocess.Popen([repo / s], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for s in ("scripts/test.sh", "scripts/demo.sh")]
    outs = [p.communicate(timeout=60) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert len(installs(fake_venv)) == 1
    assert sum("Waiting for another set-up" in err for _, err in outs) == 1
    assert not (repo / ".venv-setup.lock").exists()


def test_failing_tests_fail_ci(repo: Path, tmp_path: Path, fake_venv: Path) -> None:
    path = no_python_path(tmp_path)
    for script in ("scripts/test.sh", ".ci/run"):
        assert run(repo, script, path, FAKE_PYTEST_RC="1").returncode == 1
        assert run(repo, script, path, FAKE_PYTEST_RC="0").returncode == 0
    assert [c[0] for c in calls_of(fake_venv)].count("pytest") == 4


def test_demo_never_overwrites(repo: Path, tmp_path: Path, fake_venv: Path) -> None:
    (repo / "data").mkdir()
    (repo / "data" / "DEMO.h5").write_bytes(b"an earlier session")
    res = run(repo, "scripts/demo.sh", no_python_path(tmp_path), "--realtime")
    assert res.returncode == 0, res.stderr
    assert calls_of(fake_venv)[-1] == ["softnash", "run", "protocols/quick.yaml", "--participant", "DEMO-2",
                                       "--device", "sim", "--pilot", "--data", "data", "--answers",
                                       "protocols/answers-example.yaml", "--realtime"]
    assert (repo / "data" / "DEMO.h5").read_bytes() == b"an earlier session"
    assert "data/DEMO-2.h5" in res.stdout and ". .venv/bin/activate" in res.stdout
    assert "softnash export data/DEMO-2.h5" in res.stdout
