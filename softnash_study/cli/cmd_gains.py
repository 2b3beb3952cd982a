"""``softnash gains``: the controller gains and stability of every mode."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from softnash_study.cli import command
from softnash_study.cli.options import ProtocolArg


@command("gains")
def gains(
    protocol: ProtocolArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON document instead of a table.")] = False,
) -> None:
    """Show each mode's gains (tau, stiffness, damping, alpha(tau)), spectral radius and stability, and the
    worst case beside it: the released stylus with zero device damping and the SDK's windowed velocity."""
    from softnash_study.config.protocol import load_protocol
    from softnash_study.control import compute_gains

    lp = load_protocol(protocol)
    g = compute_gains(lp.protocol)
    if as_json:
        doc = g.to_json()
        doc["protocol_sha256"] = lp.sha256
        typer.echo(json.dumps(doc, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"{lp.protocol.study.name}: gains per mode (dt = {g.model.dt * 1e3:g} ms, "
                        f"P_r: {g.value_function})")
        for col in ("mode", "kind", "tau", "stiffness N/m (x y z)", "damping N s/m (x y z)", "alpha(tau) diag",
                    "rho fixture", "rho w/ human", "stable"):
            t.add_column(col, justify="right" if col not in ("mode", "kind") else "left")
        fmt = lambda v, d: " ".join(f"{x:.{d}f}" for x in v)  # noqa: E731
        for m in g.modes:
            t.add_row(m.name, m.kind, "-" if m.tau is None else f"{m.tau:g}", fmt(m.stiffness, 1), fmt(m.damping, 2),
                      fmt(m.alpha_tau.diagonal(), 3), f"{m.spectral_radius:.6f}", f"{m.spectral_radius_with_human:.6f}",
                      ("yes, marginal alone" if m.spectral_radius > 1 - 1e-9 else "yes") if m.stable else "NO")
        Console(width=160).print(t)
        Console(width=160).print(_release_table(g))
    for m in g.modes:
        for w in m.warnings:
            typer.echo(f"Warning: {w}", err=True)


def _release_table(g):
    """The worst case beside today's figure: nobody holds the handle, zero device damping, windowed velocity."""
    from rich.table import Table

    r0 = g.modes[0].release
    t = Table(title=f"released stylus, worst case: device damping 0 (the protocol models "
                    f"{' '.join(f'{b:g}' for b in sorted(set(g.model.damping.tolist())))} N s/m), velocity from the SDK's "
                    f"{r0.window_s * 1e3:g} ms window ({r0.window_samples} samples)")
    for col in ("mode", "K_v - k_uh alpha(tau) N s/m (x y z)", "rho as modelled", "rho released",
                "time constant", "device damping needed N s/m", "released"):
        t.add_column(col, justify="left" if col == "mode" else "right")
    for m in g.modes:
        r = m.release
        need = "-" if not r.grows else ("none suffices" if r.damping_needed == float("inf") else f"{r.damping_needed:.3g}")
        verdict = "GROWS" if r.grows else ("coasts (no force)" if r.spectral_radius > 1 - 1e-9 else "settles")
        t.add_row(m.name, " ".join(f"{v:.2f}" for v in r.net_velocity_gain), f"{m.spectral_radius:.6f}",
                  f"{r.spectral_radius:.6f}", _time_constant(r.spectral_radius, g.model.dt), need, verdict)
    return t


def _time_constant(rho: float, dt: float) -> str:
    """``T / |ln rho|``: the time the released motion takes to shrink (or grow) by a factor e."""
    from softnash_study.control.release import growth_rate_per_s

    rate = growth_rate_per_s(rho, dt)
    if abs(rate) < 1e-6:
        return "-"
    return f"{'grows' if rate > 0 else 'decays'} x e in {1 / abs(rate):.3g} s"
