"""A child process on a pseudo-terminal, for tests of what a person at a terminal sees and types.

``Pty(args, cwd)`` starts the child with stdin, stdout and stderr on one pty;
``expect(marker)`` reads until ``marker`` and returns what came before it (and it);
``send(text)`` types; ``finish()`` waits for the exit code; ``kill()`` ends it.
``answer_at_pty`` answers one questionnaire item by item and confirms it.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import time


class Pty:
    """A child process on a pseudo-terminal (stdin, stdout and stderr)."""

    def __init__(self, args, cwd):
        self.master, slave = os.openpty()
        self.proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave, cwd=cwd, start_new_session=True,
                                     close_fds=True)
        os.close(slave)
        self.buffer = b""
        self.seen = b""

    def expect(self, marker: bytes, timeout: float = 60.0) -> bytes:
        deadline = time.monotonic() + timeout
        while marker not in self.buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {marker!r}; got {self.buffer[-800:]!r}")
            ready, _, _ = select.select([self.master], [], [], left)
            if ready:
                try:
                    chunk = os.read(self.master, 65536)
                except OSError:
                    chunk = b""
                if not chunk:
                    raise AssertionError(f"pty closed before {marker!r}; got {self.buffer[-800:]!r}")
                self.buffer += chunk
                self.seen += chunk
        head, _, self.buffer = self.buffer.partition(marker)
        return head + marker

    def send(self, text: str) -> None:
        os.write(self.master, text.encode())

    def finish(self, timeout: float = 60.0) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            ready, _, _ = select.select([self.master], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(self.master, 65536)
                except OSError:
                    break
                if not chunk:
                    break
                self.seen += chunk
            elif self.proc.poll() is not None:
                break
        code = self.proc.wait(timeout=30)
        os.close(self.master)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


def answer_at_pty(child: Pty, values, *, first_bad: str | None = None) -> None:
    for i, v in enumerate(values):
        child.expect(b"Your answer")
        if i == 0 and first_bad is not None:
            child.send(first_bad + "\n")
            child.expect(b"Your answer")
        child.send(f"{v}\n")
    child.expect(b"Enter y to accept")
    child.send("y\n")
