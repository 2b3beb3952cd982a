"""``softnash validate`` and ``softnash protocol schema``."""

from __future__ import annotations

import json

import typer

from softnash_study.cli import app, command, handle_errors
from softnash_study.cli.options import ProtocolArg

protocol_app = typer.Typer(help="Protocol files: JSON Schema for editors.", no_args_is_help=True)
app.add_typer(protocol_app, name="protocol")


@command("validate")
def validate(protocol: ProtocolArg) -> None:
    """Check a protocol file and print a short summary (exit 2 with a one-line error when invalid)."""
    from softnash_study.config.protocol import load_protocol
    from softnash_study.config.duration import procedure_lines, session_duration
    from softnash_study.control import compute_gains

    from softnash_study.questionnaires import load_questionnaires

    lp = load_protocol(protocol)
    gains = compute_gains(lp.protocol)  # also checks the controller model is usable
    qs = load_questionnaires(lp.protocol.questionnaires, base_dir=protocol.resolve().parent)  # and the item files
    p = lp.protocol
    typer.echo(f"{lp.path}: valid protocol (schema {p.schema_version})")
    typer.echo(f"  study          {p.study.name} (seed {p.study.seed})")
    typer.echo(f"  modes          {len(p.modes)}: {', '.join(p.mode_names)}")
    typer.echo(f"  trial          {p.trial.duration_s:g} s at {p.trial.sample_rate_hz:g} Hz "
               f"({p.trial.n_samples} samples), fades {p.trial.fade_in_s:g}/{p.trial.fade_out_s:g} s")
    typer.echo(f"  device         {p.device.backend}")
    typer.echo(f"  force limit    {p.safety.max_force_N:g} N")
    typer.echo(f"  value function {p.controller.value_function}")
    typer.echo(f"  questionnaires {', '.join(q.name for q in p.questionnaires) or 'none'}")
    for line in procedure_lines(p):
        typer.echo(line)
    typer.echo(f"  sha256         {lp.sha256}")
    if p.tuning is not None:
        t = p.tuning
        typer.echo(f"  tuning         {t.tuning_trials} trials of tau in [{t.parameter.range[0]:g}, {t.parameter.range[1]:g}]"
                   f"{' (log scale)' if t.parameter.log_scale else ''}, then {t.comparison_trials} x "
                   f"{t.comparison_mode} and {t.comparison_trials} x RECOMMENDED, counterbalanced")
    typer.echo("  planned session, " + ("the tuning and comparison trials:" if p.tuning is not None
                                         else "one trial per mode:"))
    for line in session_duration(p, questionnaire_items={q.name: q.n_items for q in qs}).lines():
        typer.echo("  " + line)
    for m in gains.modes:
        for w in m.warnings:
            typer.echo(f"Warning: {w}", err=True)


@protocol_app.command("schema")
@handle_errors
def schema() -> None:
    """Print the JSON Schema of protocol files."""
    from softnash_study.config.protocol import protocol_json_schema

    typer.echo(json.dumps(protocol_json_schema(), indent=2))
