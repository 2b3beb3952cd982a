"""``softnash device check``: open a device, report it, stream positions, optionally push gently or run a
release test, close (:mod:`softnash_study.devices.check`)."""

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
) -> None:
    """Open the device, report its type, SDK version and communication rate, stream positions, close."""
    from softnash_study.devices.check import run_device_check

    if not run_device_check(backend=device, protocol_path=protocol, seconds=seconds, test_force_N=test_force,
                            release_test=release_test, out=typer.echo, warn=warn):
        raise typer.Exit(1)
