"""The procedure's parts in a trial table: practice trials (``--include-practice``) and
participant information (``--with-info``).

By default a table holds the measured trials (``/trials``) only.  With practice, the
practice trials of ``/practice`` are added as rows with ``practice = true`` (``trial`` is
then the position in the familiarization block); they get no BalancedScore, which stays
normalised over the measured trials alone.  With information, each field of the form
that is not ``identifying`` becomes a column ``info_<field>`` (empty where a file has no
answer); identifying fields are never read into a table.
"""

from __future__ import annotations

from typing import Any, Iterator

__all__ = ["info_cells", "info_columns", "trials_to_export"]


def trials_to_export(pdata, *, include_practice: bool) -> Iterator[tuple[Any, bool]]:
    """``(stored trial, is_practice)``: the practice trials first (when asked), then the trials."""
    if include_practice:
        for t in sorted(pdata.practice, key=lambda t: t.trial_index):
            yield t, True
    for t in sorted(pdata.trials, key=lambda t: t.trial_index):
        yield t, False


def info_cells(pdata) -> dict[str, Any]:
    """``{info_<field>: value}`` of the file's participant information, identifying fields left out."""
    info = getattr(pdata, "info", None)
    if info is None:
        return {}
    hidden = set(info.identifying)
    return {f"info_{name}": info.values.get(name) for name in info.fields if name not in hidden}


def info_columns(rows: list[dict[str, Any]]) -> list[str]:
    """The ``info_*`` columns present in ``rows``, in the order first seen."""
    out: list[str] = []
    for r in rows:
        for k in r:
            if k.startswith("info_") and k not in out:
                out.append(k)
    return out
