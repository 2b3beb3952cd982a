"""Trial table of a study: per-trial metrics and questionnaire answers, and its CSV export.

:func:`load_study` reads per-participant HDF5 files (a folder of ``*.h5`` or a list
of files) with :func:`softnash_study.storage.read_participant`, computes the paper's
metrics of every trial from the raw samples (:mod:`softnash_study.analysis.metrics`) and
returns a :class:`StudyTable`.  A file that cannot be read (damaged, foreign, not
HDF5) is skipped and listed in ``StudyTable.skipped``; the rest is used.

:func:`export` writes the table as the trial-level CSV of ``DESIGN.md`` (columns
:data:`BASE_COLUMNS`, then one column per questionnaire item, then
:data:`TAIL_COLUMNS`), with a first comment line (``#``) and a JSON sidecar saying
over which trials BalancedScore was normalised and what software and protocol made
the data.  ``samples_dir`` adds one CSV per trial with the raw samples (one row per
sample, see :func:`write_samples_csv`).  Input files are never written.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import numpy as np

from softnash_study import __version__
from softnash_study.analysis.metrics import METRIC_FIELDS, balanced_scores, trial_metrics
from softnash_study.errors import InputError, SoftNashError, StorageError
from softnash_study.records import FLAG_FADING

#: the first columns of the trial CSV, in order (DESIGN.md contract)
BASE_COLUMNS = ["participant", "trial", "mode", "tau", "complete", "rms_mm", "conflict_J", "assist_Ns", "nfi",
                "balanced_score", "soas", "tlx"]
#: the last columns, after the questionnaire items
TAIL_COLUMNS = ["scripted", "simulated", "device", "seed", "protocol_sha256"]
#: fields written by ``--samples`` (those present in a trial), one column per axis for vectors
SAMPLE_EXPORT_FIELDS = ["position", "velocity", "target", "target_velocity", "force", "force_command",
                        "human_command", "human_force"]
_UNIT_SUFFIX = {"m": "m", "m/s": "m_s", "N": "N"}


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

    @property
    def participants(self) -> list[str]:
        return sorted({r["participant"] for r in self.rows})

    @property
    def columns(self) -> list[str]:
        extra = [q for q in self.questionnaires if q not in ("soas", "tlx")]
        return BASE_COLUMNS + extra + self.item_columns + TAIL_COLUMNS

    def normalisation_text(self) -> str:
        """One sentence: over which trials BalancedScore was min-max normalised."""
        n_bs = sum(1 for r in self.rows if _finite(r["balanced_score"]))
        which = "complete and incomplete" if self.include_incomplete else "complete"
        window = "the fade windows excluded" if self.exclude_fades else "whole trials"
        return (f"BalancedScore min-max normalised over the {n_bs} exported {which} trials "
                f"({len(self.participants)} participants: {', '.join(self.participants)}; {window})")

    def meta(self) -> dict[str, Any]:
        """The facts of the header comment and the JSON sidecar."""
        n_bs = sum(1 for r in self.rows if _finite(r["balanced_score"]))
        return {
            "exported_by": f"softnash-study {__version__}",
            "data_software_versions": self.software_versions,
            "protocol_sha256": self.protocol_sha256,
            "study": self.study_names,
            "files": self.files,
            "skipped": [{"path": s.path, "reason": s.reason} for s in self.skipped],
            "n_participants": len(self.participants),
            "n_trials": len(self.rows),
            "participants": self.participants,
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
            "notes": self.notes,
        }


class ExportResult(NamedTuple):
    out: Path
    sidecar: Path
    n_rows: int
    n_files: int
    skipped: list[Skipped]
    sample_files: list[Path]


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


def load_study(data: Sequence[Path | str], *, include_incomplete: bool = False, exclude_fades: bool = False,
               on_samples: Optional[Callable[[dict[str, Any], dict[str, np.ndarray]], None]] = None) -> StudyTable:
    """Read the files in ``data`` and compute one row per trial.

    Parameters
    ----------
    data
        Folders of ``*.h5`` files and/or files.
    include_incomplete
        Also take trials with ``complete == False`` (aborted); by default only complete trials.
    exclude_fades
        Compute the metrics without the samples flagged ``FLAG_FADING``.
    on_samples
        Called as ``on_samples(row, samples)`` for each row with its raw samples (used by ``--samples``).

    Returns
    -------
    StudyTable
        ``balanced_score`` is normalised over the rows returned (see
        :func:`softnash_study.analysis.metrics.balanced_scores`).

    Raises
    ------
    InputError
        No input files.
    StorageError
        No file could be read.
    """
    from softnash_study.storage import read_participant

    files = collect_inputs(data)
    rows: list[dict[str, Any]] = []
    skipped: list[Skipped] = []
    read_ok: list[str] = []
    shas: list[str] = []
    versions: list[str] = []
    studies: list[str] = []
    notes: list[str] = []
    protocol_modes: list[tuple[str, str, Optional[float]]] = []
    item_columns: list[str] = []
    qnames: list[str] = []
    item_reverse: dict[str, bool] = {}
    item_scale: dict[str, tuple[float, float]] = {}
    item_owner: dict[str, str] = {}
    participants_seen: dict[str, str] = {}

    for path in files:
        try:
            pdata = read_participant(path)
        except (SoftNashError, OSError) as exc:
            skipped.append(Skipped(str(path), _one_line(exc)))
            continue
        except Exception as exc:  # h5py raises many kinds on a damaged file
            skipped.append(Skipped(str(path), f"{type(exc).__name__}: {_one_line(exc)}"))
            continue
        pid = str(pdata.participant)
        if pid in participants_seen:
            skipped.append(Skipped(str(path), f"participant {pid} was already read from {participants_seen[pid]}"))
            continue
        participants_seen[pid] = str(path)
        read_ok.append(str(path))
        sha = str(pdata.protocol_sha256 or "")
        if sha and sha not in shas:
            shas.append(sha)
        ver = str(pdata.software_version or "")
        if ver and ver not in versions:
            versions.append(ver)
        pm = _mode_order_from_protocol(pdata.protocol_text)
        for entry in pm:
            if entry[0] not in [m[0] for m in protocol_modes]:
                protocol_modes.append(entry)
        study = _study_name(pdata)
        if study and study not in studies:
            studies.append(study)
        device = _device_of(pdata)
        for trial in sorted(pdata.trials, key=lambda t: t.trial_index):
            if not trial.complete and not include_incomplete:
                continue
            where = f"{path}:/trials/{trial.key}"
            try:
                samples = trial.load_samples(None if on_samples else list(METRIC_FIELDS))
                m = trial_metrics(samples, dt=_dt_of(trial), exclude_fades=exclude_fades)
            except (SoftNashError, OSError, KeyError, ValueError) as exc:
                skipped.append(Skipped(where, _one_line(exc)))
                continue
            tau = float(trial.tau) if trial.tau is not None else float("nan")
            row: dict[str, Any] = {
                "participant": pid,
                "trial": int(trial.trial_index),
                "mode": str(trial.mode),
                "kind": str(trial.kind),
                "tau": tau,
                "complete": bool(trial.complete),
                "rms_mm": m.rms_mm,
                "conflict_J": m.conflict_J,
                "assist_Ns": m.assist_Ns,
                "nfi": m.nfi,
                "balanced_score": float("nan"),
                "n_samples_used": m.n_used,
                "simulated": bool(pdata.simulated),
                "device": device,
                "seed": int(trial.seed) if trial.seed is not None else None,
                "protocol_sha256": sha,
                "scripted": None,
                "file": str(path),
            }
            scripted = []
            for qname, qres in trial.questionnaires.items():
                if qname not in qnames:
                    qnames.append(qname)
                # an unfinished questionnaire keeps its answered items but gets no score
                row[qname] = float(qres.score) if qres.complete and qres.score is not None else float("nan")
                rev = list(qres.reverse_scored) or [False] * len(qres.item_ids)
                for iid, val, r in zip(qres.item_ids, qres.values, rev):
                    iid = str(iid)
                    if iid not in item_columns:
                        item_columns.append(iid)
                    row[iid] = _scalar(val)
                    item_reverse.setdefault(iid, bool(r))
                    item_owner.setdefault(iid, str(qname))
                lo, hi = qres.attrs.get("scale_min"), qres.attrs.get("scale_max")
                if lo is not None and hi is not None:
                    for iid in qres.item_ids:
                        item_scale.setdefault(str(iid), (float(_scalar(lo)), float(_scalar(hi))))
                scripted.append(bool(qres.scripted))
            if scripted:
                row["scripted"] = any(scripted)
            if m.n_nonfinite:
                notes.append(f"{where}: {m.n_nonfinite} samples with non-finite values left out of the metrics")
            rows.append(row)
            if on_samples is not None:
                on_samples(row, samples)

    if not read_ok:
        names = "; ".join(f"{s.path}: {s.reason}" for s in skipped)
        raise StorageError(f"no readable data file among {len(files)} input(s) ({names})")
    if len(shas) > 1:
        notes.append(f"the files were made with {len(shas)} different protocols (sha256 {', '.join(s[:12] for s in shas)})")

    bs = balanced_scores([r["rms_mm"] for r in rows], [r["conflict_J"] for r in rows])
    for r, b in zip(rows, bs):
        r["balanced_score"] = float(b)
    rows.sort(key=lambda r: (r["participant"], r["trial"]))

    order = [m[0] for m in protocol_modes]
    kind = {m[0]: m[1] for m in protocol_modes}
    tau = {m[0]: (float("nan") if m[2] is None else m[2]) for m in protocol_modes}
    for r in rows:
        if r["mode"] not in order:
            order.append(r["mode"])
        kind.setdefault(r["mode"], r["kind"])
        tau.setdefault(r["mode"], r["tau"])
    return StudyTable(rows=rows, item_columns=item_columns, questionnaires=qnames, mode_order=order, mode_kind=kind,
                      mode_tau=tau, item_reverse=item_reverse, item_scale=item_scale,
                      item_owner=item_owner, files=read_ok, skipped=skipped,
                      protocol_sha256=shas, software_versions=versions, study_names=studies,
                      include_incomplete=include_incomplete, exclude_fades=exclude_fades, notes=notes)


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


# --------------------------------------------------------------------------- writing


def _cell(v) -> str:
    """CSV cell text: '' for None/NaN, true/false for booleans, shortest exact repr for floats."""
    v = _scalar(v)
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def format_csv(table: StudyTable) -> str:
    """The trial CSV as text: one ``#`` comment line, the header, one line per row."""
    buf = io.StringIO()
    meta = table.meta()
    buf.write("# " + " ".join(
        f"{table.normalisation_text()}. Metrics over {meta['metrics_window']}. Exported by {meta['exported_by']}; "
        f"data written by {', '.join('softnash-study ' + v for v in table.software_versions) or 'unknown software'}; "
        f"protocol sha256 {', '.join(table.protocol_sha256) or 'unknown'}; study {', '.join(table.study_names) or '?'}."
        .split()) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    cols = table.columns
    w.writerow(cols)
    for r in table.rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def sidecar_path(out: Path) -> Path:
    """``trials.csv`` -> ``trials.json`` (the JSON sidecar next to the CSV)."""
    return Path(out).with_suffix(".json")


def _check_not_input(path: Path, inputs: Sequence[Path], what: str) -> None:
    rp = path.resolve()
    for f in inputs:
        if rp == f.resolve():
            raise InputError(f"{what}: {path} is one of the input data files; refusing to overwrite it")


def sample_csv_name(row: dict[str, Any]) -> str:
    return f"{row['participant']}_{row['trial']:02d}_{row['mode']}.csv"


def write_samples_csv(path: Path, row: dict[str, Any], samples: dict[str, np.ndarray]) -> None:
    """One trial's raw samples as CSV, one row per sample (long in time, wide in axes).

    Columns: ``participant, trial, mode, t_s``, then for each vector field present
    (:data:`SAMPLE_EXPORT_FIELDS`) ``<field>_x_<unit>, <field>_y_<unit>, <field>_z_<unit>``
    (units m, m_s, N), then ``flags`` (the status bit field) and ``fading`` (0/1).
    """
    n = int(np.asarray(samples["position"]).shape[0])
    t = np.asarray(samples["time"], float) if "time" in samples else np.arange(n) * float("nan")
    cols: list[np.ndarray] = [t[:, None]]
    names = ["t_s"]
    from softnash_study.records import SAMPLE_FIELDS, SIM_FIELDS

    units = {k: v[1] for k, v in {**SAMPLE_FIELDS, **SIM_FIELDS}.items()}
    for name in SAMPLE_EXPORT_FIELDS:
        if name in samples:
            a = np.asarray(samples[name], float).reshape(n, 3)
            suffix = _UNIT_SUFFIX.get(units.get(name, ""), "")
            names += [f"{name}_{ax}_{suffix}" if suffix else f"{name}_{ax}" for ax in "xyz"]
            cols.append(a)
    flags = np.asarray(samples.get("flags", np.zeros(n)), dtype=np.int64).reshape(n)
    cols.append(flags[:, None].astype(float))
    cols.append(((flags & FLAG_FADING) != 0)[:, None].astype(float))
    names += ["flags", "fading"]
    data = np.hstack(cols)
    prefix = ",".join(_csv_text(x).replace("%", "%%") for x in (row["participant"], str(row["trial"]), row["mode"]))
    fmt = prefix + "," + ",".join(["%.9g"] * (data.shape[1] - 2) + ["%d", "%d"])
    buf = io.StringIO()
    buf.write(",".join(["participant", "trial", "mode"] + names) + "\n")
    np.savetxt(buf, data, fmt=fmt, delimiter=",")
    _atomic_write_text(path, buf.getvalue())


def _csv_text(s: str) -> str:
    s = str(s)
    if any(ch in s for ch in ',"\n\r'):
        return '"' + s.replace('"', '""') + '"'
    return s


def _is_hdf5(path: Path) -> bool:
    """True for a file that starts with the HDF5 signature."""
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89HDF\r\n\x1a\n"
    except OSError:
        return False


def export(data: Sequence[Path | str], *, out: Path | str = "trials.csv", samples_dir: Optional[Path | str] = None,
           include_incomplete: bool = False, exclude_fades: bool = False, force: bool = False) -> ExportResult:
    """Write the trial CSV ``out``, its sidecar ``out`` with suffix ``.json`` and optionally per-trial sample CSVs.

    Raises
    ------
    InputError
        ``out`` (or its sidecar) is an input file, ``samples_dir`` is a file, or no trial was left to export;
        ``out``, its sidecar or a sample CSV exists already and ``force`` is not set (nothing is overwritten
        unless asked; an HDF5 file is never overwritten).
    StorageError
        No input file could be read.
    """
    inputs = collect_inputs(data)
    out = Path(out)
    side = sidecar_path(out)
    if out.suffix.lower() == ".json":
        raise InputError(f"--out: {out} would be its own JSON sidecar; give a .csv name")
    _check_not_input(out, inputs, "--out")
    _check_not_input(side, inputs, "--out (JSON sidecar)")
    if out.is_dir():
        raise InputError(f"--out: {out} is a folder; give a file name such as {out / 'trials.csv'}")
    for target in (out, side):
        if target.exists() and (not force or _is_hdf5(target)):
            why = "an HDF5 file, never overwritten" if _is_hdf5(target) else "exists; --force overwrites it"
            raise InputError(f"--out: {target} {why}")
    sdir = Path(samples_dir) if samples_dir is not None else None
    if sdir is not None and sdir.exists() and not sdir.is_dir():
        raise InputError(f"--samples: {sdir} exists and is not a folder")
    sample_files: list[Path] = []
    input_set = {f.resolve() for f in inputs}

    def sink(row, samples):
        path = sdir / sample_csv_name(row)
        if path.resolve() in input_set:
            raise InputError(f"--samples: {path} is one of the input data files; refusing to overwrite it")
        if path.exists() and not force:
            raise InputError(f"--samples: {path} exists; --force overwrites it")
        write_samples_csv(path, row, samples)
        sample_files.append(path)

    if sdir is not None:
        sdir.mkdir(parents=True, exist_ok=True)
    table = load_study(inputs, include_incomplete=include_incomplete, exclude_fades=exclude_fades,
                       on_samples=sink if sdir is not None else None)
    if not table.rows:
        which = "trials" if include_incomplete else "complete trials (--include-incomplete adds aborted ones)"
        raise InputError(f"nothing to export: no {which} in {len(table.files)} readable file(s)")
    _atomic_write_text(out, format_csv(table))
    _atomic_write_text(side, json.dumps({"csv": out.name, **table.meta()}, indent=2, allow_nan=False) + "\n")
    return ExportResult(out, side, len(table.rows), len(table.files), table.skipped, sample_files)
