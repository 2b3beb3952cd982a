"""External (LSL) streams stored with a trial: ``/trials/<NN>_<MODE>/external/<stream name>/``.

Written inside the trial's own commit (so they are as atomic as the samples), checked
by :func:`~softnash_study.storage.verify.verify_file`, read back by
:meth:`~softnash_study.storage.read.StoredTrial.load_external`.  Layout and clock
mapping: docs/lsl.md and docs/data-format.md.
"""

from __future__ import annotations

import re
from typing import Any

import h5py
import numpy as np

from softnash_study.errors import InputError
from softnash_study.records import EXTERNAL_FIELDS, ExternalStream
from softnash_study.storage.layout import _attrs_dict, _set_attrs

GROUP = "external"
#: an HDF5 link name: no '/', not '.' or '..', at most 128 characters
STREAM_NAME = re.compile(r"^(?!\.\.?$)[^/]{1,128}$")


def check_external(external: Any) -> dict[str, ExternalStream]:
    """Validate ``TrialRecord.external``: names, types, one length per stream."""
    if not isinstance(external, dict):
        raise InputError(f"record.external must be a dict of ExternalStream, got {type(external).__name__}")
    for name, s in external.items():
        if not isinstance(name, str) or not STREAM_NAME.match(name):
            raise InputError(f"record.external: {name!r} is not a usable stream name (1-128 characters, no '/')")
        if not isinstance(s, ExternalStream):
            raise InputError(f"record.external[{name!r}] must be an ExternalStream, got {type(s).__name__}")
        n = s.n_samples
        for field in ("data", "timestamps", "source_timestamps"):
            arr = np.asarray(getattr(s, field))
            if arr.shape[:1] != (n,):
                raise InputError(f"record.external[{name!r}].{field} has {arr.shape[:1]} rows, time has {n}")
        if np.asarray(s.clock_offsets).ndim != 2 or np.asarray(s.clock_offsets).shape[1:] != (2,):
            raise InputError(f"record.external[{name!r}].clock_offsets must have shape (k, 2)")
    return external


def _dataset(g: h5py.Group, name: str, value: np.ndarray, filters: dict[str, Any]) -> None:
    arr = np.asarray(value)
    if arr.dtype.kind in "OUS":
        d = g.create_dataset(name, data=arr.astype(object), dtype=h5py.string_dtype())
    else:
        opts = filters if arr.size else {}
        d = g.create_dataset(name, data=arr, **opts)
    unit, desc = EXTERNAL_FIELDS[name]
    d.attrs["unit"] = unit
    d.attrs["description"] = desc


def write_external(trial: h5py.Group, external: dict[str, ExternalStream], filters: dict[str, Any]) -> None:
    """Write every recorded stream of one trial under ``trial/external``."""
    if not external:
        return
    top = trial.create_group(GROUP)
    for name, s in external.items():
        g = top.create_group(name)
        for field in EXTERNAL_FIELDS:
            _dataset(g, field, getattr(s, field), filters)
        g.attrs["n_samples"] = np.int64(s.n_samples)
        _set_attrs(g, s.attrs, what=f"external stream {name}")


def external_problems(top: h5py.Group, *, where: str) -> list[str]:
    """Layout problems of ``trial/external``."""
    if not isinstance(top, h5py.Group):
        return [f"damaged: {where}/{GROUP} is not a group"]
    out = []
    for name, g in top.items():
        w = f"{where}/{GROUP}/{name}"
        if not isinstance(g, h5py.Group):
            out.append(f"damaged: {w} is not a group")
            continue
        missing = [f for f in EXTERNAL_FIELDS if f not in g]
        if missing or "n_samples" not in g.attrs:
            out.append(f"damaged: {w} lacks {', '.join(missing) or 'its n_samples attribute'}")
            continue
        n = int(g.attrs["n_samples"])
        for f in ("data", "time", "timestamps", "source_timestamps"):
            if g[f].shape[:1] != (n,):
                out.append(f"damaged: {w}/{f} has shape {g[f].shape}, expected {n} samples")
    return out


def read_external(trial: h5py.Group) -> dict[str, ExternalStream]:
    """Every external stream stored with a trial (empty when it has none)."""
    if GROUP not in trial:
        return {}
    out = {}
    for name, g in trial[GROUP].items():
        data = g["data"]
        values = data.asstr()[()] if h5py.check_string_dtype(data.dtype) else data[()]
        out[name] = ExternalStream(data=values, time=g["time"][()], timestamps=g["timestamps"][()],
                                   source_timestamps=g["source_timestamps"][()], clock_offsets=g["clock_offsets"][()],
                                   attrs={k: v for k, v in _attrs_dict(g).items() if k != "n_samples"})
    return out
