"""``softnash analyze``: the paper's statistics, report and figures of a study."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from softnash_study.cli import command, warn


@command("analyze")
def analyze_cmd(
    data: Annotated[list[Path], typer.Argument(help="A folder of per-participant .h5 files, or .h5 files.",
                                               show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for stats.json, report.md and the figures.",
                                      show_default=False)],
    reference: Annotated[str, typer.Option("--reference", help="Mode the mixed-model contrasts compare "
                                                               "against.")] = "CLASSIC",
    include_incomplete: Annotated[bool, typer.Option("--include-incomplete",
                                                     help="Also analyse aborted (incomplete) trials.")] = False,
    exclude_fades: Annotated[bool, typer.Option("--exclude-fades", help="Compute the metrics without the fade-in "
                                                                        "and fade-out samples.")] = False,
    interval: Annotated[str, typer.Option("--interval", help="Error bars of the figures: within (Cousineau-Morey "
                                                             "within-subject CIs) or between (t CIs over "
                                                             "participants).")] = "within",
    allow_mixed: Annotated[bool, typer.Option("--allow-mixed", help="Combine files made with different "
                                                                    "protocols.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Replace an earlier analysis in --out.")] = False,
) -> None:
    """RM-ANOVA with sphericity tests, mixed models (z and Satterthwaite t), paired t tests, CIs, alpha, figures."""
    from softnash_study.analysis.analyze import METRICS, analyze

    res = analyze(data, out_dir=out, reference=reference, include_incomplete=include_incomplete,
                  exclude_fades=exclude_fades, interval=interval, allow_mixed=allow_mixed, force=force)
    for s in res.skipped:
        warn(f"skipped {s.path}: {s.reason}")
    d = res.stats["data"]
    typer.echo(f"analysed {d['n_trials']} trials of {d['n_participants']} participant(s) from {len(d['files'])} "
               f"file(s)" + (f"; {len(d['exclusions'])} scheduled trial(s) excluded or replaced (see report.md)"
                             if d["exclusions"] else ""))
    for metric in METRICS:
        ms = res.stats["metrics"][metric]
        if ms.get("skipped") or ms.get("constant"):
            typer.echo(f"note: {metric}: {ms['note']}")
            continue
        for part in ("anova", "mixed"):
            if ms.get(part, {}).get("note"):
                typer.echo(f"note: {metric} {part}: {ms[part]['note']}")
    typer.echo(f"wrote {res.stats_path}, {res.report_path} and {len(res.figures)} figure(s) to {res.out_dir}")
