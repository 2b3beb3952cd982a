"""Exception tree of softnash-study.

Every error the library raises on purpose is a :class:`SoftNashError`.  Each class
mixes in the built-in exception it resembles, so callers may also catch
``ValueError`` or ``OSError``.  ``exit_code`` is what the CLI exits with: 2 for bad
input (usage, protocol, schedule, answers), other non-zero codes for runtime faults.
The CLI prints ``Error: <message>`` on one line and never a traceback.
"""

from __future__ import annotations


class SoftNashError(Exception):
    """Base class of every deliberate error; ``exit_code`` is the CLI's exit status."""

    exit_code = 1


class InputError(SoftNashError, ValueError):
    """Bad user input: a malformed file, option or value (exit 2)."""

    exit_code = 2


class ProtocolError(InputError):
    """A protocol file that does not load or validate."""


class ScheduleError(InputError):
    """A schedule file that is malformed or does not match its protocol."""


class ModelError(InputError):
    """A controller model that cannot be used (shapes, definiteness, stabilisability)."""


class AnswersError(InputError):
    """A scripted-answers file that is malformed."""


class ConvergenceError(SoftNashError, ArithmeticError):
    """An iterative solver (the LQ game) did not converge."""

    exit_code = 3


class DeviceError(SoftNashError, OSError):
    """The haptic device failed, was not found or reported an SDK error."""

    exit_code = 4


class BackendUnavailable(DeviceError):
    """A registered device backend whose module or class cannot be loaded (a missing extra, a broken install)."""


class ForcesOff(DeviceError):
    """The device turned its forces off by itself (its watchdog, force button, velocity threshold, a USB
    drop); ``cause`` names why.  The trial that sees it ends as incomplete; the device stays open, and
    ``needs_confirmation`` says the experimenter must confirm before forces come back (button, velocity)."""

    def __init__(self, message: str, *, cause: str, needs_confirmation: bool, detected_at: float = float("nan")):
        super().__init__(message)
        self.cause = cause
        self.needs_confirmation = needs_confirmation
        self.detected_at = detected_at  # monotonic clock (s) when the host saw it


class TrialAborted(SoftNashError):
    """A trial stopped before its end (fault, device error, interrupt); the samples so far are kept."""

    exit_code = 5


class StorageError(SoftNashError, OSError):
    """A data file that cannot be read or written safely."""

    exit_code = 6


class SessionInterrupted(SoftNashError):
    """The experimenter interrupted a session (Ctrl-C, end of input); committed data is safe."""

    exit_code = 130
