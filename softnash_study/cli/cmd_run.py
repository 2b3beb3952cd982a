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
    data: Annotated[Optional[Path], typer.Option("--data", help="Folder of participant files (default: the study's "
                                                                "data/ beside the protocol's folder; pilot/ with "
                                                                "--pilot).")] = None,
    answers: AnswersOpt = None,
    realtime: Annotated[Optional[bool], typer.Option("--realtime/--no-realtime",
                                                     help="Pace the loop in real time (default: on for the Omega.6 "
                                                          "and the mouse).")] = None,
    display: Annotated[Optional[bool], typer.Option("--display/--no-display",
                                                    help="Participant window (default: on for hardware, which "
                                                         "refuses to run without one unless --no-display).")] = None,
    fullscreen: Annotated[bool, typer.Option("--fullscreen", help="Participant window full screen.")] = False,
    screen: Annotated[Optional[int], typer.Option("--screen", help="Screen index of the participant window.")] = None,
    blind: Annotated[Optional[bool], typer.Option("--blind/--no-blind",
                                                  help="Hide mode names and revealing figures from the console "
                                                       "(double-blind; default: on for the Omega.6); stored in the "
                                                       "file and kept on resume.")] = None,
    pilot: Annotated[bool, typer.Option("--pilot", help="Run a generated order (no schedule) into the study's "
                                                        "pilot/ folder.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the planned order, schedule row, estimated "
                                                            "length and file; write nothing.")] = False,
    rescue_dir: Annotated[Optional[Path], typer.Option("--rescue-dir", help="Where a failed commit keeps the trial "
                                                                            "(default: the system temp folder).")] = None,
    lsl: Annotated[Optional[bool], typer.Option("--lsl/--no-lsl",
                                                help="Stream samples and markers on the Lab Streaming Layer and record "
                                                     "the protocol's lsl.record streams (default: the protocol's "
                                                     "lsl block).")] = None,
    lsl_wait: Annotated[bool, typer.Option("--lsl-wait/--no-lsl-wait",
                                           help="Wait for the protocol's lsl.record streams before the first trial "
                                                "and refuse without them.")] = True,
    no_watchdog: Annotated[bool, typer.Option("--no-watchdog", help="Run the Omega.6 without its firmware watchdog "
                                                                    "(a warning; a host stall would leave the last "
                                                                    "force on).")] = False,
    force: Annotated[bool, typer.Option("--force", help="Resume on another device unit (another serial number) "
                                                        "than the session started on.")] = False,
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
                                     fullscreen=fullscreen, screen=screen, blind=blind, pilot=pilot, dry_run=dry_run,
                                     rescue_dir=rescue_dir, lsl=lsl, lsl_wait=lsl_wait, no_watchdog=no_watchdog,
                                     force=force, info=info, skip_familiarization=skip_familiarization), ui)
    if res.dry_run:
        return
    if res.trials:
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"{res.participant}: every trial in {res.path}")
        cols = ["trial", "complete", "SoAS", "TLX", "period p50/p99/max"]
        if not ui.blind:  # blind: no mode, and no figure that gives one away
            cols[1:1] = ["mode"]
            cols[3:3] = ["RMS mm", "conflict J"]
        for c in cols:
            t.add_column(c)
        f = lambda x, d: "-" if math.isnan(x) else f"{x:.{d}f}"  # noqa: E731
        for s in res.trials:
            row = {"trial": str(s.trial_index), "mode": s.mode, "complete": "yes" if s.complete else "no",
                   "RMS mm": f(s.rms_mm, 2), "conflict J": f(s.conflict_J, 3), "SoAS": f(s.soas, 2),
                   "TLX": f(s.tlx, 1), "period p50/p99/max": s.timing}
            t.add_row(*(row[c] for c in cols))
        Console(file=sys.stderr, width=140).print(t)
    typer.echo(f"{res.path}: {'session complete' if res.finished else 'session not finished'}", err=True)
