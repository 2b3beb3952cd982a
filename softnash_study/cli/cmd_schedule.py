"""``softnash schedule``: write a counterbalanced schedule for a protocol."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import command, warn
from softnash_study.cli.options import ProtocolArg, SeedOpt


@command("schedule")
def schedule(
    protocol: ProtocolArg,
    participants: Annotated[int, typer.Option("--participants", "-n", help="Number of participants (>= 1).", show_default=False)],
    seed: SeedOpt = None,
    design: Annotated[str, typer.Option("--design", help="williams (balanced Latin square), latin (cyclic) or random.")] = "williams",
    out: Annotated[
        Optional[Path], typer.Option("--out", help="Output YAML (default: schedules/<study>-n<N>-s<seed>.yaml).", show_default=False)
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing output file.")] = False,
) -> None:
    """Counterbalance the protocol's modes over N participants and write the schedule YAML.

    Balance notes (what stays unbalanced when N is not a multiple of the number of
    sequences) go to stderr.
    """
    from softnash_study.config.protocol import load_protocol
    from softnash_study.config.schedule import default_schedule_path, make_schedule, write_schedule

    lp = load_protocol(protocol)
    sched = make_schedule(lp, participants=participants, seed=seed, design=design)
    path = write_schedule(sched, out if out is not None else default_schedule_path(sched), force=force)
    n, n_seq = len(sched.participants), sched.sequences
    typer.echo(f"Wrote {path}")
    typer.echo(f"  study      {sched.study} (protocol sha256 {sched.protocol_sha256[:12]}), seed {sched.seed}")
    typer.echo(f"  modes      {len(sched.modes)}: {', '.join(sched.modes)}")
    if sched.design == "random":
        typer.echo(f"  design     random: {n} independent permutations")
    else:
        full, extra = divmod(n, n_seq)
        typer.echo(f"  design     {sched.design}: {n_seq} sequences; {n} participants = {full} complete "
                   f"block{'s' if full != 1 else ''}" + (f" + {extra}" if extra else ""))
    typer.echo(f"  IDs        {sched.participants[0].id}..{sched.participants[-1].id}")
    for note in sched.balance_notes:
        warn(note)
