"""``softnash export``: the trial-level CSV (and optional per-trial sample CSVs) of a study."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import command, warn


@command("export")
def export_cmd(
    data: Annotated[list[Path], typer.Argument(help="A folder of per-participant .h5 files, or .h5 files.",
                                               show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="Trial CSV to write; its JSON sidecar is written next "
                                                          "to it with the suffix .json.")] = Path("trials.csv"),
    samples: Annotated[Optional[Path], typer.Option("--samples", help="Also write one CSV of raw samples per trial "
                                                                      "into this folder.")] = None,
    include_incomplete: Annotated[bool, typer.Option("--include-incomplete",
                                                     help="Also export aborted (incomplete) trials.")] = False,
    exclude_fades: Annotated[bool, typer.Option("--exclude-fades", help="Compute the metrics without the fade-in "
                                                                        "and fade-out samples.")] = False,
    allow_mixed: Annotated[bool, typer.Option("--allow-mixed", help="Combine files made with different protocols "
                                                                    "(adds a protocol_sha256 column).")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing CSV, sidecar or sample CSVs "
                                                        "(never an HDF5 file).")] = False,
    include_practice: Annotated[bool, typer.Option("--include-practice", help="Also export the familiarization's "
                                                   "practice trials (adds a practice column).")] = False,
    with_info: Annotated[bool, typer.Option("--with-info", help="Add one info_<field> column per field of the "
                                            "participant information (identifying fields never).")] = False,
) -> None:
    """Write one CSV row per complete trial: metrics, questionnaire scores and items (see docs/metrics.md).

    Damaged or foreign files are reported and skipped; the command fails only if
    nothing could be exported.  Input files are never written.
    """
    from softnash_study.analysis.export import export

    res = export(data, out=out, samples_dir=samples, include_incomplete=include_incomplete,
                 exclude_fades=exclude_fades, allow_mixed=allow_mixed, force=force,
                 include_practice=include_practice, with_info=with_info)
    for s in res.skipped:
        warn(f"skipped {s.path}: {s.reason}")
    typer.echo(f"wrote {res.out} ({res.n_rows} trials from {res.n_files} file(s)) and {res.sidecar}")
    if res.exclusions:
        typer.echo(f"note: {len(res.exclusions)} scheduled trial(s) excluded or replaced; listed in {res.sidecar}")
    if samples is not None:
        typer.echo(f"wrote {len(res.sample_files)} sample CSV(s) to {samples}")
