"""Fixtures shared by the whole suite (the tests mirror the package: tests/<subpackage>/test_*.py).

- ``fake_dhd``: the fake Force Dimension SDK (``tests/fake_dhd/fake_dhd.c``, compiled once
  per session by :mod:`fakedhd`), loaded through ``SOFTNASH_DHD_LIB`` and reset per test;
- ``repo_root``, ``quick_yaml``, ``omega6_yaml``: the repository and its shipped protocols;
- ``pty_spawn``: the one pseudo-terminal harness (:class:`Pty`): start a command on a pty,
  wait for what it prints, type into it; every child is killed at the end of the test.

Helper modules that tests import (``fakedhd``) live beside this file; pytest puts this
folder on ``sys.path`` because it holds the rootmost ``conftest.py``.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import time
from pathlib import Path
from typing import Optional, Sequence, Union

import pytest

from fakedhd import fake_dhd  # noqa: F401  (a fixture, for every test module)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's root folder."""
    return ROOT


@pytest.fixture(scope="session")
def quick_yaml() -> Path:
    """``protocols/quick.yaml``: the short protocol the session tests run."""
    return ROOT / "protocols" / "quick.yaml"


@pytest.fixture(scope="session")
def omega6_yaml() -> Path:
    """``protocols/softnash-omega6.yaml``: the paper's study protocol."""
    return ROOT / "protocols" / "softnash-omega6.yaml"


class Pty:
    """A child process with stdin, stdout and stderr on a pseudo-terminal (as a person at a terminal runs it).

    :meth:`expect` waits for a marker and consumes the output up to it; :meth:`finish` reads until
    the child exits and returns its exit code.  ``seen`` is everything the child printed;
    ``buffer`` what is not consumed yet (after :meth:`finish`: the output after the last marker).
    """

    def __init__(self, args: Sequence[str], cwd: Optional[Path] = None):
        self.master, slave = os.openpty()
        self.proc = subprocess.Popen(list(args), stdin=slave, stdout=slave, stderr=slave, cwd=cwd,
                                     start_new_session=True, close_fds=True)
        os.close(slave)
        self.buffer = b""
        self.seen = b""

    def _read(self, timeout: float) -> Optional[bytes]:
        """One chunk of output within ``timeout`` (b"" once the child closed the pty; None: nothing yet)."""
        ready, _, _ = select.select([self.master], [], [], timeout)
        if not ready:
            return None
        try:
            chunk = os.read(self.master, 65536)
        except OSError:  # EIO: the child closed the pty
            chunk = b""
        self.buffer += chunk
        self.seen += chunk
        return chunk

    def expect(self, marker: bytes, timeout: float = 60.0) -> bytes:
        """The output up to and including ``marker`` (an AssertionError with the tail on a timeout or EOF)."""
        deadline = time.monotonic() + timeout
        while marker not in self.buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {marker!r}; got {self.buffer[-800:]!r}")
            if self._read(left) == b"":
                raise AssertionError(f"pty closed before {marker!r}; got {self.buffer[-800:]!r}")
        head, _, self.buffer = self.buffer.partition(marker)
        return head + marker

    def send(self, text: Union[str, bytes]) -> None:
        """Type ``text`` (a str is UTF-8 encoded); ``\\x03`` is Ctrl-C, ``\\x04`` Ctrl-D."""
        os.write(self.master, text.encode() if isinstance(text, str) else text)

    def finish(self, timeout: float = 60.0) -> int:
        """Read until the child closes the pty or exits (at most ``timeout`` s); its exit code."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            chunk = self._read(1.0)
            if chunk == b"" or (chunk is None and self.proc.poll() is not None):
                break
        code = self.proc.wait(timeout=30)
        os.close(self.master)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


@pytest.fixture
def pty_spawn():
    """``pty_spawn(args, cwd=None) -> Pty``; children still running at the end of the test are killed."""
    children: list[Pty] = []

    def spawn(args: Sequence[str], cwd: Optional[Path] = None) -> Pty:
        child = Pty(args, cwd)
        children.append(child)
        return child

    yield spawn
    for child in children:
        child.kill()
