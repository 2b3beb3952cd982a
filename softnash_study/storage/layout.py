"""The participant file's layout: names, required attributes, compression and chunking, attribute values.

The layout, with every attribute and unit, is documented in ``docs/data-format.md``.
"""

from __future__ import annotations

import json
import re
from typing import Any, NamedTuple, Optional, Sequence, Union

import h5py
import numpy as np

from softnash_study.errors import InputError
from softnash_study.records import DEVICE_FIELDS, SAMPLE_FIELDS, SIM_FIELDS, trial_key
from softnash_study.storage.atomic import _one_line


#: HDF5 file signature (at offset 0: these files have no user block)
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
COMPRESSIONS = ("gzip", "lzf", None)
#: ``compression="auto"``: use the compression recorded in the file at creation
AUTO = "auto"
DEFAULT_GZIP_LEVEL = 4
#: target size of one chunk of a sample dataset, bytes
CHUNK_BYTES = 1 << 17
EVENT_KINDS = ("note", "pause", "resume", "skip", "repeat", "abort", "resume_session", "unskip", "finish",
               "questionnaire_interrupted", "recover", "break_start", "break_end", "skip_familiarization",
               "recommendation")
#: ``/events/trial_index`` value of an event that concerns no trial
NO_TRIAL = -1
QUESTIONNAIRE_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
MODE_NAME = re.compile(r"^[A-Z][A-Z0-9_]*$")
ABORTED_NAME = re.compile(r"^(?P<key>\d+_[A-Z][A-Z0-9_]*)_a(?P<k>\d+)$")
REQUIRED_ROOT_ATTRS = ("schema_version", "participant", "protocol_sha256", "software_version", "created")
TRIAL_ATTRS = ("mode", "kind", "tau", "trial_index", "seed", "complete", "started", "ended", "sample_rate_hz", "n_samples")
QUESTIONNAIRE_ATTRS = ("item_ids", "response_times_s", "score", "scripted", "complete", "reverse_scored")
#: attributes of a group under /aborted besides the trial attributes
ABORTED_ATTRS = ("moved_reason", "moved_at")
ALL_FIELDS = {**SAMPLE_FIELDS, **DEVICE_FIELDS, **SIM_FIELDS}
_INT64 = np.iinfo(np.int64)


class Event(NamedTuple):
    """One entry of the experimenter's log (``/events``).

    ``time`` is ISO 8601 with a timezone; ``kind`` one of :data:`EVENT_KINDS`;
    ``trial_index`` the 1-based schedule position it concerns, or None.
    """

    time: str
    kind: str
    trial_index: Optional[int]
    text: str


class PlannedTrial(NamedTuple):
    """One row of ``/schedule``: 1-based position, mode and trial seed."""

    index: int
    mode: str
    seed: int

    @property
    def key(self) -> str:
        return trial_key(self.index, self.mode)


def _filters(compression: Optional[str], level: Optional[int]) -> dict[str, Any]:
    """h5py keyword arguments of a sample dataset: compression (+ byte shuffle) and fletcher32."""
    if compression not in COMPRESSIONS:
        raise InputError(f"compression must be 'gzip', 'lzf' or None, got {compression!r}")
    out: dict[str, Any] = {"fletcher32": True}
    if compression == "gzip":
        lvl = DEFAULT_GZIP_LEVEL if level is None else level
        if not isinstance(lvl, (int, np.integer)) or isinstance(lvl, bool) or not 0 <= lvl <= 9:
            raise InputError(f"compression_level must be an integer 0..9 for gzip, got {level!r}")
        out.update(compression="gzip", compression_opts=int(lvl), shuffle=True)
    elif compression == "lzf":
        if level is not None:
            raise InputError(f"compression_level applies to gzip only, got {level!r} with lzf")
        out.update(compression="lzf", shuffle=True)
    elif level is not None:
        raise InputError(f"compression_level applies to gzip only, got {level!r} without compression")
    return out


def _file_filters(f: h5py.File, compression: Optional[str], level: Optional[int]) -> dict[str, Any]:
    if compression == AUTO:
        stored = f.attrs.get("compression", "gzip")
        stored = None if stored in ("", "none") else str(stored)
        if level is None and stored == "gzip":
            level = int(f.attrs.get("compression_level", DEFAULT_GZIP_LEVEL))
        return _filters(stored, level)
    return _filters(compression, level)


def _chunk_rows(n: int, row_bytes: int) -> int:
    """Rows per chunk: about :data:`CHUNK_BYTES` per chunk, split evenly so the last chunk is not mostly empty."""
    target = max(1, CHUNK_BYTES // max(row_bytes, 1))
    n_chunks = max(1, -(-n // target))
    return max(1, -(-n // n_chunks))


def _attr_value(value: Any, *, what: str) -> Any:
    """A Python value as an HDF5 attribute value (None means: leave the attribute out).

    str, bool, int, float and numpy scalars are stored as such; lists, tuples and
    arrays of them as arrays; dicts as JSON text.
    """
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, np.integer)):
        if not _INT64.min <= int(value) <= _INT64.max:
            raise InputError(f"{what} does not fit in int64, got {value!r}")
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, str):
        return value
    if isinstance(value, dict):
        try:
            return json.dumps(value, sort_keys=True, default=str)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{what} cannot be stored: {_one_line(exc)}") from None
    if isinstance(value, (list, tuple, np.ndarray)):
        items = list(np.asarray(value, dtype=object).ravel()) if isinstance(value, np.ndarray) else list(value)
        if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
            return value
        if len(items) == 0:
            return np.array([], dtype=h5py.string_dtype())
        if all(isinstance(v, str) for v in items):
            return np.array(items, dtype=h5py.string_dtype())
        if all(isinstance(v, (bool, np.bool_)) for v in items):
            return np.array(items, dtype=bool)
        if all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in items):
            return np.array(items, dtype=np.int64)
        if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
               for v in items):
            return np.array(items, dtype=np.float64)
        raise InputError(f"{what} must be a list of str, bool or numbers, got {value!r}")
    raise InputError(f"{what} has an unsupported type {type(value).__name__}: {value!r}")


def _set_attrs(obj: Union[h5py.Group, h5py.Dataset], values: dict[str, Any], *, what: str) -> None:
    for k, v in values.items():
        conv = _attr_value(v, what=f"{what} attribute {k!r}")
        if conv is not None:
            obj.attrs[k] = conv


def _validate_attrs(values: Any, *, what: str, reserved: Sequence[str] = ()) -> dict[str, Any]:
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise InputError(f"{what} must be a dict, got {type(values).__name__}")
    for k, v in values.items():
        if not isinstance(k, str) or not k or "/" in k:
            raise InputError(f"{what} key must be a non-empty string without '/', got {k!r}")
        if k in reserved:
            raise InputError(f"{what} key {k!r} is reserved for the storage layout")
        _attr_value(v, what=f"{what} {k!r}")
    return values


def _py(value: Any) -> Any:
    """An HDF5 attribute value as a plain Python value (arrays become lists)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        return [_py(v) for v in value.tolist()] if value.dtype.kind in "OSU" else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _attrs_dict(obj: Union[h5py.Group, h5py.Dataset]) -> dict[str, Any]:
    return {k: _py(v) for k, v in obj.attrs.items()}
