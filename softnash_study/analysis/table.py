"""Trial table of a study: per-trial metrics, questionnaire answers and what was left out.

:func:`load_study` reads per-participant HDF5 files (a folder of ``*.h5`` or a list
of files) with :func:`softnash_study.storage.read_participant`, computes the paper's
metrics of every trial from the raw samples (:mod:`softnash_study.analysis.metrics`) and
returns a :class:`StudyTable`.  A file that cannot be read (damaged, foreign, not
HDF5) is skipped and listed in ``StudyTable.skipped``; the rest is used.  Trials
skipped, repeated, incomplete or never run are listed in ``StudyTable.exclusions``
(:mod:`softnash_study.analysis.exclusions`).  Files made with different protocols are
refused unless ``allow_mixed``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import numpy as np

from softnash_study import __version__
from softnash_study.analysis.exclusions import trial_exclusions
from softnash_study.analysis.metrics import METRIC_FIELDS, balanced_scores, trial_metrics
from softnash_study.config.tuning import RECOMMENDED_MODE, TUNE_MODE
from softnash_study.errors import InputError, SoftNashError, StorageError

#: the first columns of the trial CSV, in order (DESIGN.md contract)
BASE_COLUMNS = ["participant", "trial", "mode", "tau", "complete", "rms_mm", "conflict_J", "assist_Ns", "nfi",
                "balanced_score", "soas", "tlx"]
#: the last columns, after the questionnaire items (``protocol_sha256`` only with ``allow_mixed``)
TAIL_COLUMNS = ["scripted", "simulated", "device", "seed"]
#: appended last for a study of an adaptive protocol (docs/data-format.md, docs/tuning.md); empty for TUNE-less rows
TUNING_COLUMNS = ["tuning_index", "tuning_method", "tuning_acquisition", "tuning_posterior_mean",
                  "tuning_posterior_sd", "recommended_tau"]


class Skipped(NamedTuple):
    """A file (or one trial in it) left out, and why."""

    path: str  #: file name, or ``file:/trials/<key>`` for one trial
    reason: str


@dataclass
class StudyTable:
    """One row per analysed trial, with what the rows came from."""

    rows: list[dict[str, Any]]
    item_columns: list[str]  #: questionnaire item ids in questionnaire, then item order
    questionnaires: list[str]  #: questionnaire names seen (soas, tlx, custom ...)
    mode_order: list[str]  #: the protocol's mode order (modes seen in no protocol appended)
    mode_kind: dict[str, str]
    mode_tau: dict[str, float]
    item_reverse: dict[str, bool]  #: item id -> reverse-scored
    item_scale: dict[str, tuple[float, float]]  #: item id -> (min, max) where the file says
    item_owner: dict[str, str]  #: item id -> questionnaire name
    files: list[str]  #: files read
    skipped: list[Skipped]
    protocol_sha256: list[str]
    software_versions: list[str]
    study_names: list[str]
    include_incomplete: bool
    exclude_fades: bool
    notes: list[str] = field(default_factory=list)
    exclusions: list[dict[str, Any]] = field(default_factory=list)  #: see analysis.exclusions
    allow_mixed: bool = False
    simulated_participants: list[str] = field(default_factory=list)
    include_practice: bool = False  #: practice rows (column ``practice``) were read
    info_columns: list[str] = field(default_factory=list)  #: ``info_<field>`` columns (``with_info``)
    adaptive: bool = False  #: a file holds tuning trials: the :data:`TUNING_COLUMNS` are appended

    @property
    def participants(self) -> list[str]:
        return sorted({r["participant"] for r in self.rows})

    @property
    def scripted_answers(self) -> bool:
        return any(r.get("scripted") for r in self.rows)

    @property
    def columns(self) -> list[str]:
        extra = [q for q in self.questionnaires if q not in ("soas", "tlx")]
        return BASE_COLUMNS + extra + self.item_columns + TAIL_COLUMNS + (
            ["protocol_sha256"] if self.allow_mixed else []) + (
            ["practice"] if self.include_practice else []) + self.info_columns + (
            TUNING_COLUMNS if self.adaptive else [])

    def normalisation_text(self) -> str:
        """One sentence: over which trials BalancedScore was min-max normalised."""
        n_bs = sum(1 for r in self.rows if _finite(r["balanced_score"]))
        which = "complete and incomplete" if self.include_incomplete else "complete"
        window = "the fade windows excluded" if self.exclude_fades else "whole trials"
        practice = "; practice trials not normalised" if self.include_practice else ""
        return (f"BalancedScore min-max normalised over the {n_bs} exported {which} trials "
                f"({len(self.participants)} participants: {', '.join(self.participants)}; {window}{practice})")

    def meta(self) -> dict[str, Any]:
        """Provenance, normalisation and exclusions: the JSON sidecar of the CSV."""
        n_bs = sum(1 for r in self.rows if _finite(r["balanced_score"]))
        return {
            "exported_by": f"softnash-study {__version__}",
            "data_software_versions": self.software_versions,
            "protocol_sha256": self.protocol_sha256,
            "study": self.study_names,
            "files": self.files,
            "skipped": [{"path": s.path, "reason": s.reason} for s in self.skipped],
            "exclusions": self.exclusions,
            "n_participants": len(self.participants),
            "n_trials": len(self.rows),
            "participants": self.participants,
            "simulated_participants": self.simulated_participants,
            "scripted_answers": self.scripted_answers,
            "balanced_score": {
                "normalised_over": "exported trials",
                "n_trials": n_bs,
                "trials": [f"{r['participant']}:{r['trial']:02d}_{r['mode']}" for r in self.rows
                           if _finite(r["balanced_score"])],
                "include_incomplete": self.include_incomplete,
                "exclude_fades": self.exclude_fades,
                "text": self.normalisation_text(),
                "degenerate_rule": "if max == min the normalised value is 0 (each trial at the minimum)",
            },
            "metrics_window": "fade windows excluded" if self.exclude_fades else "whole trial",
            "mode_order": self.mode_order,
            "columns": self.columns,
            "include_practice": self.include_practice,
            "info_columns": self.info_columns,
            "notes": self.notes,
        }


def _finite(x) -> bool:
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) and math.isfinite(x)


def collect_inputs(data: Sequence[Path | str]) -> list[Path]:
    """The HDF5 files named by ``data``: each entry a file, or a folder whose ``*.h5`` files are taken (sorted)."""
    if not data:
        raise InputError("DATA: give a folder of .h5 files or one or more .h5 files")
    files: list[Path] = []
    for entry in data:
        p = Path(entry)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in (".h5", ".hdf5") and q.is_file())
            if not found:
                raise InputError(f"DATA: no .h5 files in folder {p}")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"DATA: no such file or folder: {p}")
    seen: set[Path] = set()
    unique = []
    for f in files:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            unique.append(f)
    return unique


def _mode_order_from_protocol(text: Optional[str]) -> list[tuple[str, str, Optional[float]]]:
    """(name, kind, tau) of the modes in a protocol text, in protocol order; [] if unreadable."""
    if not text:
        return []
    import yaml

    try:
        doc = yaml.safe_load(text)
        out = []
        for m in doc.get("modes", []):
            tau = m.get("tau")
            out.append((str(m["name"]), str(m.get("kind", "")), None if tau is None else float(tau)))
        return out
    except Exception:  # a protocol text we cannot parse only loses the ordering
        return []


def _scalar(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    return v


def _dt_of(trial) -> float:
    rate = _scalar(trial.attrs.get("sample_rate_hz")) if trial.attrs is not None else None
    if rate is not None and _finite(float(rate)) and float(rate) > 0:
        return 1.0 / float(rate)
    raise StorageError(f"trial {trial.key}: attribute sample_rate_hz is missing or not > 0")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _study_name(pdata) -> str:
    name = _scalar((pdata.attrs or {}).get("study"))
    if name:
        return str(name)
    if pdata.protocol_text:
        import yaml

        try:
            return str(yaml.safe_load(pdata.protocol_text)["study"]["name"])
        except Exception:
            return ""
    return ""


def _device_of(pdata) -> str:
    """The device backend that made the data (``device_backend`` root attribute), else sim/unknown."""
    dev = getattr(pdata, "device", None) or {}
    for key in ("backend", "name", "kind"):
        v = _scalar(dev.get(key))
        if v:
            return str(v)
    return "sim" if pdata.simulated else ""


class _Collector:
    """What :func:`load_study` gathers over the files (mode order, items, provenance)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []
        self.skipped: list[Skipped] = []
        self.read_ok: list[str] = []
        self.sha_files: dict[str, list[str]] = {}
        self.versions: list[str] = []
        self.studies: list[str] = []
        self.notes: list[str] = []
        self.protocol_modes: list[tuple[str, str, Optional[float]]] = []
        self.item_columns: list[str] = []
        self.qnames: list[str] = []
        self.item_reverse: dict[str, bool] = {}
        self.item_scale: dict[str, tuple[float, float]] = {}
        self.item_owner: dict[str, str] = {}
        self.participants_seen: dict[str, str] = {}
        self.exclusions: list[dict[str, Any]] = []
        self.simulated: list[str] = []
        self.adaptive = False

    def add_file_facts(self, path: Path, pdata) -> None:
        sha = str(pdata.protocol_sha256 or "")
        self.sha_files.setdefault(sha, []).append(Path(path).name)
        ver = str(pdata.software_version or "")
        if ver and ver not in self.versions:
            self.versions.append(ver)
        for entry in _mode_order_from_protocol(pdata.protocol_text):
            if entry[0] not in [m[0] for m in self.protocol_modes]:
                self.protocol_modes.append(entry)
        study = _study_name(pdata)
        if study and study not in self.studies:
            self.studies.append(study)
        if pdata.simulated:
            self.simulated.append(str(pdata.participant))

    def add_questionnaires(self, row: dict[str, Any], trial) -> None:
        scripted = []
        for qname, qres in trial.questionnaires.items():
            if qname not in self.qnames:
                self.qnames.append(qname)
            # an unfinished questionnaire keeps its answered items but gets no score
            row[qname] = float(qres.score) if qres.complete and qres.score is not None else float("nan")
            rev = list(qres.reverse_scored) or [False] * len(qres.item_ids)
            for iid, val, r in zip(qres.item_ids, qres.values, rev):
                iid = str(iid)
                if iid not in self.item_columns:
                    self.item_columns.append(iid)
                row[iid] = _scalar(val)
                self.item_reverse.setdefault(iid, bool(r))
                self.item_owner.setdefault(iid, str(qname))
            lo, hi = qres.attrs.get("scale_min"), qres.attrs.get("scale_max")
            if lo is not None and hi is not None:
                for iid in qres.item_ids:
                    self.item_scale.setdefault(str(iid), (float(_scalar(lo)), float(_scalar(hi))))
            scripted.append(bool(qres.scripted))
        if scripted:
            row["scripted"] = any(scripted)


def _trial_row(pid: str, trial, m, pdata, *, sha: str, device: str, path: Path) -> dict[str, Any]:
    return {"participant": pid, "trial": int(trial.trial_index), "mode": str(trial.mode), "kind": str(trial.kind),
            "tau": float(trial.tau) if trial.tau is not None else float("nan"), "complete": bool(trial.complete),
            "rms_mm": m.rms_mm, "conflict_J": m.conflict_J, "assist_Ns": m.assist_Ns, "nfi": m.nfi,
            "balanced_score": float("nan"), "n_samples_used": m.n_used, "simulated": bool(pdata.simulated),
            "device": device, "seed": int(trial.seed) if trial.seed is not None else None, "protocol_sha256": sha,
            "scripted": None, "file": str(path), "practice": False}


def _tuning_cells(trial, pdata) -> dict[str, Any]:
    """The adaptive protocol's columns of one trial (storage/tuning.py): the choice, and the participant's recommendation."""
    cells = {k: _scalar(trial.attrs.get(k)) for k in TUNING_COLUMNS[:-1]}
    cells["recommended_tau"] = (pdata.tuning or {}).get("recommended_tau")
    return cells


def _read_file(c: _Collector, path: Path, *, include_incomplete: bool, exclude_fades: bool, on_samples,
               include_practice: bool = False, with_info: bool = False) -> None:
    """Add one participant file's trials to ``c`` (or record why it is skipped)."""
    from softnash_study.analysis.procedure_rows import info_cells, trials_to_export
    from softnash_study.storage import read_participant

    try:
        pdata = read_participant(path)
    except (SoftNashError, OSError) as exc:
        c.skipped.append(Skipped(str(path), _one_line(exc)))
        return
    except Exception as exc:  # h5py raises many kinds on a damaged file
        c.skipped.append(Skipped(str(path), f"{type(exc).__name__}: {_one_line(exc)}"))
        return
    pid = str(pdata.participant)
    if pid in c.participants_seen:
        c.skipped.append(Skipped(str(path), f"participant {pid} was already read from {c.participants_seen[pid]}"))
        return
    c.participants_seen[pid] = str(path)
    c.read_ok.append(str(path))
    c.add_file_facts(path, pdata)
    sha, device = str(pdata.protocol_sha256 or ""), _device_of(pdata)
    qseen = tuple(dict.fromkeys(q for t in pdata.trials if t.complete for q in t.questionnaires))
    c.exclusions += trial_exclusions(pdata, include_incomplete=include_incomplete, questionnaires=qseen)
    info = info_cells(pdata) if with_info else {}
    for trial, practice in trials_to_export(pdata, include_practice=include_practice):
        if not trial.complete and not include_incomplete:
            continue
        where = f"{path}:{trial.group}"
        try:
            samples = trial.load_samples(None if on_samples else list(METRIC_FIELDS))
            m = trial_metrics(samples, dt=_dt_of(trial), exclude_fades=exclude_fades)
        except (SoftNashError, OSError, KeyError, ValueError) as exc:
            c.skipped.append(Skipped(where, _one_line(exc)))
            continue
        row = {**_trial_row(pid, trial, m, pdata, sha=sha, device=device, path=path), "practice": practice, **info}
        if pdata.adaptive:
            row.update(_tuning_cells(trial, pdata))
            c.adaptive = True
        c.add_questionnaires(row, trial)
        if m.n_nonfinite:
            c.notes.append(f"{where}: {m.n_nonfinite} samples with non-finite values left out of the metrics")
        c.rows.append(row)
        if on_samples is not None:
            on_samples(row, samples, trial)


def _check_protocols(c: _Collector, allow_mixed: bool) -> None:
    known = {s: f for s, f in c.sha_files.items() if s}
    if len(known) <= 1:
        return
    groups = "; ".join(f"{s[:12]}: {', '.join(f)}" for s, f in known.items())
    if not allow_mixed:
        raise InputError(f"DATA: the files come from {len(known)} different protocols ({groups}); analyse them "
                         "separately, or pass --allow-mixed to combine them (adds a protocol_sha256 column)")
    c.notes.append(f"files from {len(known)} different protocols combined (--allow-mixed): {groups}")


def load_study(data: Sequence[Path | str], *, include_incomplete: bool = False, exclude_fades: bool = False,
               allow_mixed: bool = False, include_practice: bool = False, with_info: bool = False,
               on_samples: Optional[Callable[..., None]] = None) -> StudyTable:
    """Read the files in ``data`` and compute one row per trial.

    ``include_incomplete`` also takes trials with ``complete == False``; ``exclude_fades``
    computes the metrics without the samples flagged ``FLAG_FADING``; ``allow_mixed``
    combines files of different protocols; ``on_samples(row, samples, trial)`` is called for each
    row with its raw samples (``--samples``).  ``balanced_score`` is normalised over the rows
    returned (:func:`softnash_study.analysis.metrics.balanced_scores`).  ``include_practice`` adds the
    practice trials (column ``practice``, no BalancedScore) and ``with_info`` the participant information
    (``info_<field>``, identifying fields never); see :mod:`softnash_study.analysis.procedure_rows`.

    Raises
    ------
    InputError
        No input files, or files of different protocols without ``allow_mixed``.
    StorageError
        No file could be read.
    """
    from softnash_study.analysis.procedure_rows import info_columns

    files = collect_inputs(data)
    c = _Collector()
    for path in files:
        _read_file(c, path, include_incomplete=include_incomplete, exclude_fades=exclude_fades, on_samples=on_samples,
                   include_practice=include_practice, with_info=with_info)
    if not c.read_ok:
        names = "; ".join(f"{s.path}: {s.reason}" for s in c.skipped)
        raise StorageError(f"no readable data file among {len(files)} input(s) ({names})")
    _check_protocols(c, allow_mixed)
    measured = [r for r in c.rows if not r["practice"]]  # practice rows get none (procedure_rows)
    bs = balanced_scores([r["rms_mm"] for r in measured], [r["conflict_J"] for r in measured])
    for r, b in zip(measured, bs):
        r["balanced_score"] = float(b)
    c.rows.sort(key=lambda r: (r["participant"], not r["practice"], r["trial"]))
    c.exclusions.sort(key=lambda r: (r["participant"], r["trial"]))
    order = [m[0] for m in c.protocol_modes]
    kind = {m[0]: m[1] for m in c.protocol_modes}
    tau = {m[0]: (float("nan") if m[2] is None else m[2]) for m in c.protocol_modes}
    for r in c.rows:
        if r["mode"] not in order:
            order.append(r["mode"])
        kind.setdefault(r["mode"], r["kind"])
        tau.setdefault(r["mode"], r["tau"])
    for m in (TUNE_MODE, RECOMMENDED_MODE):  # an adaptive study's: a tau per trial or per participant, not per mode
        if m in tau:
            tau[m] = float("nan")
    return StudyTable(rows=c.rows, item_columns=c.item_columns, questionnaires=c.qnames, mode_order=order,
                      mode_kind=kind, mode_tau=tau, item_reverse=c.item_reverse, item_scale=c.item_scale,
                      item_owner=c.item_owner, files=c.read_ok, skipped=c.skipped,
                      protocol_sha256=[s for s in c.sha_files if s], software_versions=c.versions,
                      study_names=c.studies, include_incomplete=include_incomplete, exclude_fades=exclude_fades,
                      notes=c.notes, exclusions=c.exclusions, allow_mixed=allow_mixed,
                      simulated_participants=sorted(c.simulated), include_practice=include_practice,
                      info_columns=info_columns(c.rows), adaptive=c.adaptive)
