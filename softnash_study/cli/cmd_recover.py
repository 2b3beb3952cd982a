"""``softnash recover RESCUE_FILE --data DIR``: import a trial kept by a failed commit."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from softnash_study.cli import command


@command("recover")
def recover_cmd(
    rescue: Annotated[Path, typer.Argument(help="The rescue file named by the failed session.", show_default=False)],
    data: Annotated[Path, typer.Option("--data", help="Folder of the participant's file.", show_default=False)],
) -> None:
    """Commit a rescue file into DIR/<participant>.h5 exactly as the failed commit would have.

    A rescue imported before, or a trial stored complete since, is refused (exit 2).
    """
    from softnash_study.storage.rescue import import_rescue

    typer.echo(import_rescue(rescue, data))
