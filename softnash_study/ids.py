"""The one participant-ID rule: 1 to 64 characters, each a letter, a digit, ``-`` or ``_``.

The ID names the participant's file (``data/<ID>.h5``), so it can hold no path
separator, no dot and no space; the session, the schedule and storage all check
it here.
"""

from __future__ import annotations

import re
from typing import Any

from softnash_study.errors import InputError

__all__ = ["ID_RULE", "PARTICIPANT_ID", "check_participant_id", "is_participant_id"]

#: letters, digits, '-' and '_', 1 to 64 of them
PARTICIPANT_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
#: the rule in words, for error messages
ID_RULE = "IDs may contain only letters, digits, '-' and '_' (1-64 characters)"


def is_participant_id(value: Any) -> bool:
    """Whether ``value`` is a string that follows the participant-ID rule."""
    return isinstance(value, str) and PARTICIPANT_ID.fullmatch(value) is not None


def check_participant_id(value: Any, *, what: str = "participant") -> str:
    """``value`` if it is a valid participant ID, else :class:`InputError` naming ``what``."""
    if not is_participant_id(value):
        raise InputError(f"{what}: {ID_RULE}, got {value!r}")
    return value
