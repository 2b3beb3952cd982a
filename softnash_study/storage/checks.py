"""Validation of what a caller asks storage to write (one :class:`~softnash_study.errors.InputError` line each).
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any

import numpy as np

from softnash_study.errors import InputError
from softnash_study.ids import check_participant_id
from softnash_study.records import SAMPLE_FIELDS, QuestionnaireResult, TrialRecord
from softnash_study.storage.external import check_external
from softnash_study.storage.layout import (
    ABORTED_ATTRS, ALL_FIELDS, EVENT_KINDS, Event, MODE_NAME, QUESTIONNAIRE_ATTRS, QUESTIONNAIRE_NAME,
    TRIAL_ATTRS, _INT64, _validate_attrs,
)


def _check_iso(value: Any, *, what: str, allow_empty: bool = False) -> str:
    if not isinstance(value, str):
        raise InputError(f"{what} must be an ISO 8601 time string, got {value!r}")
    if allow_empty and value == "":
        return value
    try:
        parsed = datetime.fromisoformat(value)
    except ValueError:
        raise InputError(f"{what} must be an ISO 8601 time, got {value!r}") from None
    if parsed.tzinfo is None:
        raise InputError(f"{what} must include a timezone, got {value!r}")
    return value


def _check_schedule(schedule_trials: Any, loaded_protocol: Any) -> list[tuple[str, int]]:
    if not isinstance(schedule_trials, (list, tuple)) or len(schedule_trials) == 0:
        raise InputError(f"schedule_trials must be a non-empty list of (mode, seed), got {schedule_trials!r}")
    from softnash_study.config.tuning import schedule_mode_names

    modes = set(schedule_mode_names(loaded_protocol.protocol))
    out = []
    for i, row in enumerate(schedule_trials, start=1):
        if not isinstance(row, (list, tuple)) or len(row) != 2:
            raise InputError(f"schedule_trials[{i - 1}] must be (mode, seed), got {row!r}")
        mode, seed = row
        if mode not in modes:
            raise InputError(f"schedule_trials[{i - 1}]: mode {mode!r} is not a mode of the protocol "
                             f"({', '.join(sorted(modes))})")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= _INT64.max:
            raise InputError(f"schedule_trials[{i - 1}]: seed must be a non-negative integer, got {seed!r}")
        out.append((str(mode), int(seed)))
    return out


def _check_record(record: Any) -> dict[str, np.ndarray]:
    """Validate a trial record; return its samples as arrays (no copy)."""
    if not isinstance(record, TrialRecord):
        raise InputError(f"record must be a TrialRecord, got {type(record).__name__}")
    idx = record.trial_index
    if isinstance(idx, bool) or not isinstance(idx, (int, np.integer)) or idx < 1:
        raise InputError(f"record.trial_index must be an integer >= 1, got {idx!r}")
    if not isinstance(record.mode, str) or not MODE_NAME.match(record.mode):
        raise InputError(f"record.mode must be an upper-case mode name, got {record.mode!r}")
    if record.kind not in ("softnash", "classic", "none"):
        raise InputError(f"record.kind must be softnash, classic or none, got {record.kind!r}")
    if not isinstance(record.tau, (int, float, np.floating, np.integer)) or isinstance(record.tau, bool):
        raise InputError(f"record.tau must be a number (NaN where not applicable), got {record.tau!r}")
    if not isinstance(record.complete, (bool, np.bool_)):
        raise InputError(f"record.complete must be a bool, got {record.complete!r}")
    _check_iso(record.started, what="record.started")
    _check_iso(record.ended, what="record.ended", allow_empty=not record.complete)
    rate = record.sample_rate_hz
    if not isinstance(rate, (int, float, np.floating, np.integer)) or not math.isfinite(rate) or rate <= 0:
        raise InputError(f"record.sample_rate_hz must be a positive number, got {rate!r}")
    if isinstance(record.seed, bool) or not isinstance(record.seed, (int, np.integer)):
        raise InputError(f"record.seed must be an integer, got {record.seed!r}")
    _validate_attrs(record.attrs, what="record.attrs", reserved=TRIAL_ATTRS + ABORTED_ATTRS)
    if not isinstance(record.samples, dict):
        raise InputError(f"record.samples must be a dict of arrays, got {type(record.samples).__name__}")
    missing = [k for k in SAMPLE_FIELDS if k not in record.samples]
    if missing:
        raise InputError(f"record.samples lacks {', '.join(missing)}")
    arrays: dict[str, np.ndarray] = {}
    n = None
    for name, value in record.samples.items():
        if name not in ALL_FIELDS:
            raise InputError(f"record.samples has an unknown field {name!r} (known: {', '.join(ALL_FIELDS)})")
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            raise InputError(f"record.samples[{name!r}] must be numeric, got dtype {arr.dtype}")
        trailing = ALL_FIELDS[name][0]
        if arr.ndim != 1 + len(trailing) or arr.shape[1:] != trailing:
            want = "(N" + "".join(f", {t}" for t in trailing) + ")"
            raise InputError(f"record.samples[{name!r}]: expected shape {want} but found {arr.shape}")
        if n is None:
            n = arr.shape[0]
        elif arr.shape[0] != n:
            raise InputError(f"record.samples[{name!r}] has {arr.shape[0]} samples, 'time' and the others {n}")
        arrays[name] = arr
    check_external(record.external)
    return arrays


def _check_questionnaires(results: Any, *, what: str) -> dict[str, QuestionnaireResult]:
    if results is None:
        return {}
    if not isinstance(results, dict):
        raise InputError(f"{what} must be a dict name -> QuestionnaireResult, got {type(results).__name__}")
    for name, q in results.items():
        if not isinstance(q, QuestionnaireResult):
            raise InputError(f"{what}[{name!r}] must be a QuestionnaireResult, got {type(q).__name__}")
        if not isinstance(name, str) or not QUESTIONNAIRE_NAME.match(name) or name != q.name:
            raise InputError(f"{what}: key {name!r} must be the questionnaire's lower-case name {q.name!r}")
        n_items = len(q.item_ids)
        if not all(isinstance(i, str) and i for i in q.item_ids):
            raise InputError(f"questionnaire {name}: item_ids must be non-empty strings, got {q.item_ids!r}")
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in q.values):
            raise InputError(f"questionnaire {name}: values must be integers, got {q.values!r}")
        if q.complete and len(q.values) != n_items:
            raise InputError(f"questionnaire {name}: {len(q.values)} values for {n_items} items")
        if len(q.values) > n_items:
            raise InputError(f"questionnaire {name}: {len(q.values)} values for {n_items} items")
        if len(q.response_times_s) != len(q.values):
            raise InputError(f"questionnaire {name}: {len(q.response_times_s)} response times for "
                             f"{len(q.values)} values")
        if q.reverse_scored and len(q.reverse_scored) != n_items:
            raise InputError(f"questionnaire {name}: reverse_scored has {len(q.reverse_scored)} entries for "
                             f"{n_items} items")
        if not isinstance(q.score, (int, float, np.integer, np.floating)) or isinstance(q.score, bool):
            raise InputError(f"questionnaire {name}: score must be a number (NaN if not scored), got {q.score!r}")
        _validate_attrs(q.attrs, what=f"questionnaire {name} attrs", reserved=QUESTIONNAIRE_ATTRS + ("unit", "description"))
    return results


def _check_events(events: Any) -> list[Event]:
    if not isinstance(events, (list, tuple)):
        raise InputError(f"events must be a list of Event, got {type(events).__name__}")
    out = []
    for i, ev in enumerate(events):
        if not isinstance(ev, tuple) or len(ev) != 4:
            raise InputError(f"events[{i}] must be an Event(time, kind, trial_index, text), got {ev!r}")
        ev = Event(*ev)
        _check_iso(ev.time, what=f"events[{i}].time")
        if ev.kind not in EVENT_KINDS:
            raise InputError(f"events[{i}].kind must be one of {', '.join(EVENT_KINDS)}, got {ev.kind!r}")
        if ev.trial_index is not None and (isinstance(ev.trial_index, bool)
                                           or not isinstance(ev.trial_index, (int, np.integer))
                                           or ev.trial_index < 1):
            raise InputError(f"events[{i}].trial_index must be None or an integer >= 1, got {ev.trial_index!r}")
        if not isinstance(ev.text, str):
            raise InputError(f"events[{i}].text must be a string, got {ev.text!r}")
        out.append(ev)
    return out


def _check_common(*, participant: Any, loaded_protocol: Any, schedule_trials: Any, schedule_meta: Any,
                  simulated: Any, device: Any) -> list[tuple[str, int]]:
    check_participant_id(participant)
    for attr in ("protocol", "text", "sha256"):
        if not hasattr(loaded_protocol, attr):
            raise InputError(f"loaded_protocol must be a LoadedProtocol (from load_protocol), got "
                             f"{type(loaded_protocol).__name__}")
    schedule = _check_schedule(schedule_trials, loaded_protocol)
    _validate_attrs(schedule_meta, what="schedule_meta")
    _validate_attrs(device, what="device")
    if not isinstance(simulated, (bool, np.bool_)):
        raise InputError(f"simulated must be a bool, got {simulated!r}")
    return schedule
