"""``softnash calibrate``: fit free protocol values to observed per-mode targets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import command
from softnash_study.cli.options import ProtocolArg, SeedOpt


@command("calibrate")
def calibrate(
    protocol: ProtocolArg,
    target: Annotated[Path, typer.Option("--target", help="Per-mode targets: CSV (mode,metric,mean[,sd,n,ci_low,ci_high]), YAML, or an exported trials.csv.")],
    free: Annotated[list[str], typer.Option("--free", help="A value to fit: path=low:high[:log], or a SPEC YAML file (repeatable).")],
    studies: Annotated[int, typer.Option("--studies", help="Simulated studies per evaluation (common random numbers).")] = 2,
    participants: Annotated[Optional[int], typer.Option("--participants", help="Participants per simulated study (default: the table's n, else 12).")] = None,
    seed: SeedOpt = None,
    budget: Annotated[int, typer.Option("--budget", help="Most evaluations the optimiser may make.")] = 60,
    out: Annotated[Optional[Path], typer.Option("--out", help="Calibrated protocol file (default: <protocol>-calibrated.yaml); the report goes to <out>.calibration/.")] = None,
    hold_out: Annotated[list[str], typer.Option("--hold-out", help="Metrics of the table left out of the loss and reported as predictions (e.g. nfi,balanced_score).")] = [],  # noqa: B006
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="A running dask scheduler, e.g. tcp://host:8786 (default: a local cluster, one worker per core).")] = None,
    workers: Annotated[int, typer.Option("--workers", help="Local worker processes (0: one per core; 1: in this process, no dask; ignored with --scheduler).")] = 0,
) -> None:
    """Fit the simulated population (or any numeric protocol value) to observed per-mode means."""
    import sys

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from softnash_study.calibration.run import calibrate as run
    from softnash_study.calibration.show import print_report

    console = Console(file=sys.stderr, width=120)
    with Progress(TextColumn("calibrating"), BarColumn(), MofNCompleteColumn(), TextColumn("best loss {task.fields[best]}"),
                  TimeElapsedColumn(), console=console, transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("fit", total=budget, best="-")
        if (scheduler or workers != 1) and sys.stderr.isatty():  # the wait before the first evaluation
            prog.console.print(f"evaluations on the dask cluster at {scheduler}" if scheduler else
                               f"starting {workers} local dask worker(s)" if workers else
                               "starting the local dask workers (one per core)", highlight=False)

        def update(problem) -> None:
            # the optimiser's evaluations, then two per free value for the sensitivity at the optimum
            prog.update(task, completed=problem.lookups, total=budget + 2 * len(problem.params),
                        best=f"{problem.best:.4g}")

        res = run(protocol, target=target, free=free, studies=studies, participants=participants, seed=seed,
                  budget=budget, out=out, hold_out=hold_out, scheduler=scheduler, workers=workers, on_eval=update)
    print_report(res, Console(width=120))
