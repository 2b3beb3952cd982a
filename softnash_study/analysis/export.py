"""``softnash export``: the trial CSV of a study, its JSON sidecar and optional per-trial sample CSVs.

:func:`export` writes the :class:`~softnash_study.analysis.table.StudyTable` of the
files as the trial-level CSV of ``DESIGN.md``: the first line is the header row
(columns :data:`BASE_COLUMNS`, then one column per questionnaire item, then
:data:`TAIL_COLUMNS`, plus ``protocol_sha256`` when files of several protocols are
combined with ``allow_mixed``), so that ``pandas.read_csv`` and R's ``read.csv`` read it
with their defaults.  Provenance, the BalancedScore normalisation and the excluded
trials go to the JSON sidecar.  ``samples_dir`` adds one CSV per trial with the raw
samples (one row per sample, see :func:`write_samples_csv`).  Input files are never
written.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import numpy as np

from softnash_study.analysis.table import (BASE_COLUMNS, TAIL_COLUMNS, Skipped, StudyTable, _scalar,
                                           collect_inputs, load_study)
from softnash_study.errors import InputError
from softnash_study.records import FLAG_FADING
from softnash_study.storage import atomic_write_text, is_hdf5

__all__ = ["BASE_COLUMNS", "TAIL_COLUMNS", "ExportResult", "Skipped", "StudyTable", "collect_inputs",
           "export", "format_csv", "load_study", "write_samples_csv"]
#: fields written by ``--samples`` (those present in a trial), one column per axis for vectors
SAMPLE_EXPORT_FIELDS = ["position", "velocity", "target", "target_velocity", "force", "force_command",
                        "human_command", "human_force"]
_UNIT_SUFFIX = {"m": "m", "m/s": "m_s", "N": "N"}


class ExportResult(NamedTuple):
    out: Path
    sidecar: Path
    n_rows: int
    n_files: int
    skipped: list[Skipped]
    sample_files: list[Path]
    exclusions: list[dict[str, Any]]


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
    """The trial CSV as text: the header row, then one line per row (no comment lines)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = table.columns
    w.writerow(cols)
    for r in table.rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def sidecar_path(out: Path) -> Path:
    """``trials.csv`` -> ``trials.json`` (the JSON sidecar next to the CSV)."""
    return Path(out).with_suffix(".json")


def _check_not_input(path: Path, inputs: Sequence[Path], what: str) -> None:
    rp = path.resolve()
    for f in inputs:
        if rp == f.resolve():
            raise InputError(f"{what}: {path} is one of the input data files; refusing to overwrite it")


def sample_csv_name(row: dict[str, Any]) -> str:
    practice = "practice_" if row.get("practice") else ""
    return f"{row['participant']}_{practice}{row['trial']:02d}_{row['mode']}.csv"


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
    atomic_write_text(path, buf.getvalue())


def external_csv_name(row: dict[str, Any], stream: str) -> str:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in stream)
    return f"{row['participant']}_{row['trial']:02d}_{row['mode']}_{safe}.csv"


def write_external_csv(path: Path, stream) -> None:
    """One external (LSL) stream of one trial: ``time_s`` on the trial clock, then one column per channel label."""
    labels = str(stream.attrs.get("channel_labels", "")).split(",")
    n_ch = stream.data.shape[1] if stream.data.ndim == 2 else 1
    if len(labels) != n_ch:
        labels = [f"ch{i}" for i in range(n_ch)]
    buf = io.StringIO()
    buf.write(",".join(["time_s"] + [_csv_text(x) for x in labels]) + "\n")
    data = stream.data.reshape(len(stream.time), n_ch)
    if data.dtype.kind in "biuf":
        np.savetxt(buf, np.hstack([np.asarray(stream.time, float)[:, None], data.astype(float)]), fmt="%.9g",
                   delimiter=",")
    else:  # a string stream (markers of another program)
        for t, row in zip(stream.time, data):
            buf.write(f"{t:.9g}," + ",".join(_csv_text(v) for v in row) + "\n")
    atomic_write_text(path, buf.getvalue())


def _csv_text(s: str) -> str:
    s = str(s)
    if any(ch in s for ch in ',"\n\r'):
        return '"' + s.replace('"', '""') + '"'
    return s


def export(data: Sequence[Path | str], *, out: Path | str = "trials.csv", samples_dir: Optional[Path | str] = None,
           include_incomplete: bool = False, exclude_fades: bool = False, allow_mixed: bool = False,
           force: bool = False, include_practice: bool = False, with_info: bool = False) -> ExportResult:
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
        if target.exists() and (not force or is_hdf5(target)):
            why = "an HDF5 file, never overwritten" if is_hdf5(target) else "exists; --force overwrites it"
            raise InputError(f"--out: {target} {why}")
    sdir = Path(samples_dir) if samples_dir is not None else None
    if sdir is not None and sdir.exists() and not sdir.is_dir():
        raise InputError(f"--samples: {sdir} exists and is not a folder")
    sample_files: list[Path] = []
    input_set = {f.resolve() for f in inputs}

    def claim(path: Path) -> Path:
        if path.resolve() in input_set:
            raise InputError(f"--samples: {path} is one of the input data files; refusing to overwrite it")
        if path.exists() and not force:
            raise InputError(f"--samples: {path} exists; --force overwrites it")
        sample_files.append(path)
        return path

    def sink(row, samples, trial):
        write_samples_csv(claim(sdir / sample_csv_name(row)), row, samples)
        for name, stream in trial.load_external().items():  # LSL streams recorded with the trial (docs/lsl.md)
            write_external_csv(claim(sdir / external_csv_name(row, name)), stream)

    if sdir is not None:
        sdir.mkdir(parents=True, exist_ok=True)
    table = load_study(inputs, include_incomplete=include_incomplete, exclude_fades=exclude_fades,
                       allow_mixed=allow_mixed, include_practice=include_practice, with_info=with_info,
                       on_samples=sink if sdir is not None else None)
    if not table.rows:
        which = "trials" if include_incomplete else "complete trials (--include-incomplete adds aborted ones)"
        raise InputError(f"nothing to export: no {which} in {len(table.files)} readable file(s)")
    atomic_write_text(out, format_csv(table))
    atomic_write_text(side, json.dumps({"csv": out.name, **table.meta()}, indent=2, allow_nan=False) + "\n")
    return ExportResult(out, side, len(table.rows), len(table.files), table.skipped, sample_files, table.exclusions)
