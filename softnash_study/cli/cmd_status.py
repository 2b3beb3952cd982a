"""``softnash status [DATA]``: one line per participant of a data folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from softnash_study.cli import command


@command("status")
def status_cmd(
    data: Annotated[Path, typer.Argument(help="Folder of participant files, or a protocol YAML (its study's data "
                                              "folder).")] = Path("data"),
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """Trials complete/skipped/incomplete/left, what comes next, finished or not, and the last activity.

    Only reads the files; a session running now is shown with its process.
    """
    import json

    from softnash_study.session.status import status_of

    folder, rows = status_of(data)
    if as_json:
        typer.echo(json.dumps({"data": str(folder), "participants": [r.as_dict() for r in rows]}, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{folder}: {len(rows)} participant(s)")
    adaptive = any(r.tuning_done is not None for r in rows)  # an adaptive protocol: its progress and recommendation
    for c in ("participant", "complete", "skipped", "incomplete", "left", "next", "finished", "last activity", "note") + (
            ("tuned", "recommended tau") if adaptive else ()):
        t.add_column(c)
    for r in rows:
        nums = lambda xs: ", ".join(map(str, xs)) or "-"  # noqa: E731
        note = r.problem or (f"running: {r.running}" if r.running else "") or ("" if r.started else "not started") or \
            (f"{r.repeats} repeat(s), {r.skips} skip(s), {r.undone_skips} undone" if r.repeats or r.skips else "")
        t.add_row(r.participant, f"{len(r.complete)}/{r.planned}", nums(r.skipped), nums(r.incomplete),
                  str(len(r.left)), r.next, "yes" if r.finished else "no", r.last_activity[:19].replace("T", " "), note,
                  *((_tuned(r), _recommended(r)) if adaptive else ()))
    Console(width=160).print(t)


def _tuned(r) -> str:
    return "-" if r.tuning_done is None else str(r.tuning_done)


def _recommended(r) -> str:
    if r.recommended_tau is None:
        return "hidden (blind)" if r.blind and r.tuning_done is not None else "-"
    lo, hi = r.recommended_range or (None, None)
    return f"{r.recommended_tau:.3g}" + (f" ({lo:.3g}-{hi:.3g})" if lo is not None else "")
