"""The one clock stamp: local time, ISO 8601 with timezone offset, millisecond resolution.

Every time written to a participant file, a schedule or an export (a trial's
``started``/``ended``, an event, ``created``, ``modified``) comes from :func:`now_iso`,
e.g. ``2026-03-02T14:05:09.123+01:00``.
"""

from __future__ import annotations

from datetime import datetime

__all__ = ["now_iso"]


def now_iso(timespec: str = "milliseconds") -> str:
    """Now, local time with its UTC offset, ISO 8601 to the millisecond (``timespec="seconds"``: to the second)."""
    return datetime.now().astimezone().isoformat(timespec=timespec)
