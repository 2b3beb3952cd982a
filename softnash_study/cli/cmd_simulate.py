"""``softnash simulate``: a whole study on simulated participants."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from softnash_study.cli import command
from softnash_study.cli.options import AnswersOpt, ProtocolArg, ScheduleOpt, SeedOpt


@command("simulate")
def simulate(
    protocol: ProtocolArg,
    participants: Annotated[int, typer.Option("--participants", "-n", help="Number of simulated participants.")],
    seed: SeedOpt = None,
    data: Annotated[Path, typer.Option("--data", help="Output folder of participant files.")] = Path("data/sim"),
    answers: AnswersOpt = None,
    schedule: ScheduleOpt = None,
    workers: Annotated[int, typer.Option("--workers", help="Processes (0: one per core, up to the batches).")] = 0,
    batch_trials: Annotated[int, typer.Option("--batch-trials", help="Trials per batch (memory vs speed).")] = 48,
    compression: Annotated[str, typer.Option("--compression", help="HDF5 filter of the files: none, lzf or gzip.")] = "none",
) -> None:
    """Run every scheduled trial of N simulated participants and write their HDF5 files."""
    import math
    import sys

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from softnash_study.config.protocol import load_protocol
    from softnash_study.config.tuning import schedule_mode_names
    from softnash_study.simulator.study import simulate_study, summary_by_mode

    lp = load_protocol(protocol)
    console = Console(file=sys.stderr, width=120)
    with Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.percentage:>5.1f}%  {task.fields[rate]}"),
                  TimeElapsedColumn(), console=console, transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("sim", total=1, rate="")

        def update(done: int, total: int) -> None:
            prog.update(task, completed=done, total=total, rate=f"{done / 1e6:.2f} M steps")

        res = simulate_study(lp, participants=participants, data_dir=data, seed=seed, schedule_path=schedule,
                             answers_path=answers, workers=workers, batch_trials=batch_trials, on_progress=update,
                             compression=None if compression == "none" else compression)
    sim_s = res.steps * lp.protocol.trial.dt
    typer.echo(f"{len(res.files)} participant files in {data}: {res.steps / 1e6:.2f} M servo steps in {res.wall_s:.2f} s "
               f"({sim_s / res.wall_s:.0f}x real time)")
    t = Table(title=f"{lp.protocol.study.name}: simulated, {participants} participants (means per mode)")
    for c in ("mode", "tau", "trials", "RMS mm", "conflict J", "NFI", "BalancedScore"):
        t.add_column(c, justify="right")
    f = lambda x, d: "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{d}f}"  # noqa: E731
    for row in summary_by_mode(res.trials, schedule_mode_names(lp.protocol)):
        t.add_row(row["mode"], f(row["tau"], 0), str(row["n"]), f(row["rms_mm"], 2), f(row["conflict_J"], 3),
                  f(row["nfi"], 4), f(row["balanced_score"], 3))
    Console(width=120).print(t)
