"""``softnash preview``: a simulated trial shown in the participant window."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import command
from softnash_study.cli.options import ProtocolArg


@command("preview")
def preview(
    protocol: ProtocolArg,
    mode: Annotated[str, typer.Option("--mode", help="Assistance mode to simulate (a mode name of the protocol).")],
    seconds: Annotated[Optional[float], typer.Option("--seconds", help="Trial length, s (default: the protocol's).")] = None,
    screenshot: Annotated[Optional[Path], typer.Option("--screenshot", help="Save the last tracking frame as this PNG.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing --screenshot file.")] = False,
    fullscreen: Annotated[bool, typer.Option("--fullscreen", help="Fill the screen.")] = False,
    screen: Annotated[Optional[int], typer.Option("--screen", help="Screen (SDL display) index to open the window on.")] = None,
) -> None:
    """Simulate one trial of MODE and show it as the participant would see it.

    Real time on a screen; headless (SDL_VIDEODRIVER=dummy) it runs as fast as possible.
    """
    from softnash_study.config.protocol import load_protocol
    from softnash_study.simulator.preview import preview_trial

    lp = load_protocol(protocol)
    res = preview_trial(lp, mode=mode, seconds=seconds, screenshot=screenshot, force=force, fullscreen=fullscreen,
                        screen=screen)
    pace = "real time" if res.realtime else "headless, as fast as possible"
    typer.echo(f"preview: {res.mode}, {res.duration_s:g} s simulated, {res.frames} frames ({pace}), "
               f"RMS error {res.rms_error_mm:.1f} mm")
    if res.screenshot is not None:
        typer.echo(f"screenshot: {res.screenshot} ({res.size[0]}x{res.size[1]})")
