"""``softnash power``: how many participants a study needs, from many simulated studies."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import command
from softnash_study.cli.options import ProtocolArg, SeedOpt
from softnash_study.errors import InputError


def _sizes(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"--participants: expected comma-separated integers such as 8,12,16, got {text!r}") from None


@command("power")
def power(
    protocol: ProtocolArg,
    participants: Annotated[str, typer.Option("--participants", "-n", help="Sample sizes, comma-separated: 8,12,16,24.")],
    studies: Annotated[int, typer.Option("--studies", help="Simulated studies per sample size.")] = 500,
    seed: SeedOpt = None,
    alpha: Annotated[float, typer.Option("--alpha", help="Significance level (after Holm).")] = 0.05,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="A running dask scheduler, e.g. tcp://host:8786 (default: a local cluster, one worker per core).")] = None,
    workers: Annotated[int, typer.Option("--workers", help="Local worker processes (0: one per core; ignored with --scheduler).")] = 0,
    out: Annotated[Path, typer.Option("--out", help="Output folder (finished chunks are kept there: rerun to continue).")] = Path("power"),
) -> None:
    """Power of the planned contrasts against the number of participants, from simulated studies."""
    import sys

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from softnash_study.simulator.power import run_power
    from softnash_study.config.protocol import load_protocol

    lp = load_protocol(protocol)
    sizes = _sizes(participants)
    console = Console(file=sys.stderr)
    columns = (TextColumn("studies"), BarColumn(), MofNCompleteColumn(), TextColumn("elapsed"), TimeElapsedColumn(),
               TextColumn("left"), TimeRemainingColumn())
    # 2 redraws a second: a study ends every ~0.3 s, and the driver shares the cores with the workers
    with Progress(*columns, console=console, transient=False, refresh_per_second=2,
                  disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("power", total=None)
        state = {"first": None}

        def update(done: int, total: int) -> None:
            if state["first"] is None:  # studies saved by an earlier run: counted, but not in the rate (ETA)
                state["first"] = done
                prog.reset(task, total=total, completed=done)
                if done:
                    prog.console.print(f"continuing: {done} of {total} studies already saved in {out}")
                if done < total and sys.stderr.isatty():  # the wait before the first study is done
                    prog.console.print(f"connecting to {scheduler}" if scheduler else
                                       f"starting {workers} local dask worker(s)" if workers else
                                       "starting the local dask workers (one per core)")
            else:
                prog.update(task, completed=done)

        res = run_power(lp, participants=sizes, studies=studies, out_dir=out, seed=seed, alpha=alpha,
                        scheduler=scheduler, workers=workers, on_progress=update)
    where = scheduler if scheduler else f"{res.workers} local worker(s)"
    ran = f"{res.studies_run} simulated now on {where}" if res.studies_run else "all from saved chunks"
    names = sorted({f.stem for f in res.files if f.suffix == ".png"})
    typer.echo(f"{res.studies_total} studies ({ran}); wrote power.json, power.csv and "
               f"{' and '.join(n + '.{pdf,svg,png}' for n in names)} in {out}")
    typer.echo(f"power (mixed model, Holm p < {alpha:g} in the expected direction; paired t in power.csv):")
    for c in res.power["contrasts"]:
        cells = "  ".join(f"n={r['participants']}: {_pct(r['mixed']['power'])}" for r in c["by_n"])
        typer.echo(f"  {c['label']:<44s} {cells}")


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"
