"""Options shared by several commands, defined once (typer ``Annotated`` aliases)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.devices.factory import backend_help

ProtocolArg = Annotated[Path, typer.Argument(help="Protocol YAML file.", show_default=False)]
DataDir = Annotated[Path, typer.Option("--data", help="Folder of per-participant HDF5 files.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed (default: the protocol's study seed).")]
DeviceOpt = Annotated[Optional[str], typer.Option("--device", help=f"Device backend: {backend_help()} (default: the protocol's).")]
AnswersOpt = Annotated[Optional[Path], typer.Option("--answers", help="YAML of scripted questionnaire answers (no terminal needed).")]
ScheduleOpt = Annotated[Optional[Path], typer.Option("--schedule", help="Schedule YAML (default: the protocol's in schedules/).")]
