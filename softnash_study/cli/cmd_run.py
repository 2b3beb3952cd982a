"""``softnash run``: one participant's session (new or resumed)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import command
from softnash_study.cli.options import AnswersOpt, DeviceOpt, ProtocolArg, ScheduleOpt


@command("run")
def run(
    protocol: ProtocolArg,
    participant: Annotated[str, typer.Option("--participant", "-p", help="Participant ID (letters, digits, - and _).")],
    schedule: ScheduleOpt = None,
    device: DeviceOpt = None,
    data: Annotated[Path, typer.Option("--data", help="Folder of participant files.")] = Path("data"),
    answers: AnswersOpt = None,
    realtime: Annotated[Optional[bool], typer.Option("--realtime/--no-realtime",
                                                     help="Pace the loop in real time (default: on for hardware).")] = None,
    display: Annotated[Optional[bool], typer.Option("--display/--no-display",
                                                    help="Participant window (default: on for hardware).")] = None,
    fullscreen: Annotated[bool, typer.Option("--fullscreen", help="Participant window full screen.")] = False,
    screen: Annotated[Optional[int], typer.Option("--screen", help="Screen index of the participant window.")] = None,
    blind: Annotated[bool, typer.Option("--blind", help="Hide mode names from the console too (double-blind); "
                                                          "the file still records them.")] = False,
    lsl: Annotated[Optional[bool], typer.Option("--lsl/--no-lsl",
                                                help="Stream samples and markers on the Lab Streaming Layer and record "
                                                     "the protocol's lsl.record streams (default: the protocol's "
                                                     "lsl block).")] = None,
    lsl_wait: Annotated[bool, typer.Option("--lsl-wait/--no-lsl-wait",
                                           help="Wait for the protocol's lsl.record streams before the first trial "
                                                "and refuse without them.")] = True,
    info: Annotated[Optional[Path], typer.Option("--info", help="Participant information form answers (YAML "
                                                                "field: value) instead of asking at the terminal.")] = None,
    skip_familiarization: Annotated[bool, typer.Option("--skip-familiarization",
                                                       help="Go straight to the measured trials (logged in the "
                                                            "file's /events).")] = False,
) -> None:
    """Run a participant's scheduled trials with questionnaires after each; resumes an interrupted session."""
    import math
    import sys

    from softnash_study.session import SessionOptions, SessionUI, run_session

    ui = SessionUI(inp=sys.stdin, out=sys.stdout, err=sys.stderr)
    res = run_session(SessionOptions(protocol=protocol, participant=participant, schedule=schedule, device=device,
                                     data_dir=data, answers=answers, realtime=realtime, display=display,
                                     fullscreen=fullscreen, screen=screen, blind=blind, lsl=lsl,
                                     lsl_wait=lsl_wait, info=info, skip_familiarization=skip_familiarization), ui)
    if res.trials:
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"{res.participant}: this session ({res.path})")
        for c in ("trial", "mode", "complete", "RMS mm", "conflict J", "SoAS", "TLX", "period p50/p99/max"):
            t.add_column(c)
        f = lambda x, d: "-" if math.isnan(x) else f"{x:.{d}f}"  # noqa: E731
        for s in res.trials:
            t.add_row(str(s.trial_index), ui.mode(s.mode), "yes" if s.complete else "no", f(s.rms_mm, 2), f(s.conflict_J, 3),
                      f(s.soas, 2), f(s.tlx, 1), s.timing)
        Console(file=sys.stderr, width=140).print(t)
    typer.echo(f"{res.path}: {'session complete' if res.finished else 'session not finished'}", err=True)
