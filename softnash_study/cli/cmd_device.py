"""``softnash device check``: open a device, report it, stream positions, optionally push gently, run the
axis-sign test, the workspace sweep or a release test, close (:mod:`softnash_study.devices.check`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from softnash_study.cli import app, handle_errors, warn
from softnash_study.cli.options import DeviceOpt
from softnash_study.devices.check import TEST_FORCE_MAX_N

device_app = typer.Typer(name="device", help="Haptic device utilities.", no_args_is_help=True,
                         add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None)
app.add_typer(device_app, name="device")


@device_app.command("check")
@handle_errors
def check(
    device: DeviceOpt = None,
    protocol: Annotated[Optional[Path], typer.Option("--protocol", help="Protocol YAML: device settings, force "
                                                     "bound and sample rate.")] = None,
    seconds: Annotated[float, typer.Option("--seconds", help="How long to stream positions (and, with "
                                           "--test-force, how long to push), s.")] = 3.0,
    test_force: Annotated[Optional[float], typer.Option("--test-force", help=f"Also push along +z with this "
                                                        f"force, N (at most {TEST_FORCE_MAX_N:g}), faded in and "
                                                        f"out.")] = None,
    release_test: Annotated[Optional[str], typer.Option("--release-test", metavar="MODE", help="Run MODE's fixture "
                                                        "with a stationary target: move the handle off, let go; "
                                                        "reports whether it settles (needs --protocol; exit 1 if "
                                                        "not).")] = None,
    axis_test: Annotated[Optional[float], typer.Option("--axis-test", help=f"Also push +-N along each axis "
                                                       f"(at most {TEST_FORCE_MAX_N:g} N; hold the handle "
                                                       f"lightly) and check the sign of each displacement.")] = None,
    sweep: Annotated[bool, typer.Option("--sweep", help="Also visit the corners of the protocol's workspace box "
                                        "and report which are reachable (needs --protocol).")] = False,
    sweep_seconds: Annotated[float, typer.Option("--sweep-seconds", help="Time to reach each corner, s.")] = 15.0,
) -> None:
    """Open the device, report its type, SDK version and communication rate, stream positions, close."""
    from softnash_study.devices.check import CheckRequest, run_device_check

    req = CheckRequest(backend=device, protocol_path=protocol, seconds=seconds, test_force_N=test_force,
                       release_test=release_test, axis_test_N=axis_test, sweep=sweep, sweep_seconds=sweep_seconds)
    if not run_device_check(req, out=typer.echo, warn=warn, prompt=lambda text: typer.echo(text, err=True)):
        raise typer.Exit(1)
