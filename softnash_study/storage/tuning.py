"""Adaptive (tuned-tau) studies in the participant file: the per-trial tuning record and /tuning.

A tuning trial (schedule mode ``TUNE``) is stored like any trial, with its ``tau`` the tau
the optimiser chose and these attributes (:data:`TRIAL_TUNING_ATTRS`): the choice
(``tuning_index``, ``tuning_method``, ``tuning_acquisition``, ``tuning_posterior_mean``,
``tuning_posterior_sd``) and the per-trial metrics the objective was computed from
(``tuning_rms_mm``, ``tuning_conflict_J``, ``tuning_nfi``; ratings are the trial's
questionnaire scores).  The history of a participant, and so every later choice, is a
function of these stored values alone (docs/tuning.md).

The recommendation (the posterior-mean optimum after the last tuning trial, used by the
``RECOMMENDED`` comparison trials) is the group ``/tuning`` with the attributes
:data:`RECOMMENDATION_ATTRS`; it is written once, by :func:`commit_recommendation` (through
the journaled commit of :mod:`~softnash_study.storage.write`) or with the whole file by
:func:`~softnash_study.storage.write.write_participant`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Optional

import h5py
import numpy as np

from softnash_study.errors import InputError, StorageError
from softnash_study.storage.atomic import PathLike, participant_lock
from softnash_study.storage.layout import Event, _attrs_dict

TUNING_GROUP = "tuning"
#: attribute -> (unit, description) of a tuning trial's record (``/trials/<NN>_TUNE``)
TRIAL_TUNING_ATTRS: dict[str, tuple[str, str]] = {
    "tuning_index": ("", "1-based position among the participant's tuning trials"),
    "tuning_method": ("", "initial (space-filling point), ei or ucb: how tau was chosen"),
    "tuning_acquisition": ("", "acquisition value at the chosen tau (NaN for initial points)"),
    "tuning_posterior_mean": ("", "GP posterior mean of the objective J at the chosen tau, before the trial (NaN: initial)"),
    "tuning_posterior_sd": ("", "GP posterior SD of J at the chosen tau, before the trial (NaN: initial)"),
    "tuning_rms_mm": ("mm", "RMS tracking error of the trial as the objective used it"),
    "tuning_conflict_J": ("J", "conflict energy of the trial as the objective used it"),
    "tuning_nfi": ("", "NFI of the trial as the objective used it"),
}
#: attribute -> (unit, description) of ``/tuning``
RECOMMENDATION_ATTRS: dict[str, tuple[str, str]] = {
    "recommended_tau": ("", "grid tau of the smallest GP posterior mean of J after the last tuning trial"),
    "posterior_mean": ("", "posterior mean of J at the recommended tau"),
    "posterior_sd": ("", "posterior SD of J at the recommended tau"),
    "tau_low": ("", "2.5 % quantile of the optimum over joint posterior samples"),
    "tau_high": ("", "97.5 % quantile of the optimum over joint posterior samples"),
    "tuning_trials": ("", "tuning trials the recommendation was computed from"),
    "computed": ("", "ISO 8601 time the recommendation was stored"),
}
_FLOATS = ("recommended_tau", "posterior_mean", "posterior_sd", "tau_low", "tau_high")


def check_recommendation(rec: Any) -> dict[str, Any]:
    """A recommendation dict with every attribute of :data:`RECOMMENDATION_ATTRS`, checked."""
    if not isinstance(rec, dict):
        raise InputError(f"recommendation must be a dict, got {type(rec).__name__}")
    missing = [k for k in RECOMMENDATION_ATTRS if k not in rec]
    unknown = [k for k in rec if k not in RECOMMENDATION_ATTRS]
    if missing or unknown:
        raise InputError(f"recommendation: missing {missing or '-'}, unknown {unknown or '-'}")
    for k in _FLOATS:
        v = rec[k]
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise InputError(f"recommendation.{k} must be a finite number, got {v!r}")
    n = rec["tuning_trials"]
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise InputError(f"recommendation.tuning_trials must be an integer >= 2, got {n!r}")
    if not isinstance(rec["computed"], str):
        raise InputError(f"recommendation.computed must be an ISO 8601 string, got {rec['computed']!r}")
    return rec


def write_recommendation(f: h5py.File, rec: dict[str, Any], *, path: Path) -> None:
    """Create ``/tuning`` in an open, writable file (refused if it exists: a recommendation is fixed)."""
    if TUNING_GROUP in f:
        raise StorageError(f"{path}: /tuning is stored already; a recommendation is never replaced")
    g = f.create_group(TUNING_GROUP)
    g.attrs["description"] = "the recommended tau of the adaptive protocol (docs/tuning.md)"
    for k in _FLOATS:
        g.attrs[k] = np.float64(rec[k])
    g.attrs["tuning_trials"] = np.int64(rec["tuning_trials"])
    g.attrs["computed"] = str(rec["computed"])


def read_recommendation(f: h5py.File) -> Optional[dict[str, Any]]:
    """``/tuning`` as a dict, or None when the file has none."""
    g = f.get(TUNING_GROUP)
    if g is None:
        return None
    a = _attrs_dict(g)
    return {k: a[k] for k in RECOMMENDATION_ATTRS if k in a}


def commit_recommendation(path: PathLike, rec: dict[str, Any], *, events: Optional[list[Event]] = None) -> None:
    """Store the recommendation (and optionally events) in one atomic commit."""
    from softnash_study.storage.checks import _check_events
    from softnash_study.storage.write import _append_events, _commit, _require_file

    path = Path(path)
    rec = check_recommendation(rec)
    evs = _check_events(events or [])
    _require_file(path)
    with participant_lock(path, timeout_s=5.0):

        def mutate(f: h5py.File) -> None:
            write_recommendation(f, rec, path=path)
            _append_events(f, evs)

        _commit(path, mutate)
