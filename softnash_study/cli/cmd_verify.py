"""``softnash verify PATH...``: check participant (and rescue) files, every chunk's checksum."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from softnash_study.cli import command


@command("verify")
def verify_cmd(
    paths: Annotated[list[Path], typer.Argument(help="Participant or rescue files, or folders of them (*.h5).",
                                                show_default=False)],
) -> None:
    """Check each file's layout and read every dataset in full, so that the checksum of every chunk
    is verified; a commit interrupted by a crash is rolled back first (as every softnash command
    does), so the file can then be opened with other tools.  Exit 0 when every file is intact,
    6 when one is damaged (each problem is printed, one line each)."""
    from softnash_study.storage.verify import verify_paths

    damaged = 0
    checked = verify_paths(paths)
    for path, problems in checked:
        if problems:
            damaged += 1
            for line in problems:
                typer.echo(line, err=True)
        else:
            typer.echo(f"{path}: intact")
    if damaged:
        typer.echo(f"Error: {damaged} of {len(checked)} file(s) failed the check", err=True)
        raise typer.Exit(6)
