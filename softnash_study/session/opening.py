"""What a session opens besides the device: the participant window and the LSL streams; and
the refusal of modes that drive a released stylus on hardware (checked before anything is written).
"""

from __future__ import annotations

from softnash_study.errors import InputError
from softnash_study.session.ui import SessionUI


def refuse_active_modes(gains, p, modes: list[str], *, hardware: bool, ui: SessionUI) -> None:
    """A hardware session refuses modes whose fixture puts energy into a released, undamped stylus
    (``StudyGains.active_modes``) unless the protocol sets ``safety.allow_active_modes: true``."""
    active = [m for m in gains.active_modes if m in set(modes)]
    if not active or not hardware:
        return
    names = ", ".join(active)
    if not p.safety.allow_active_modes:
        raise InputError(f"{names}: puts energy into a released stylus with zero device damping (see `softnash "
                         "gains`); a hardware run needs safety.allow_active_modes: true in the protocol, after a "
                         "release test (`softnash device check --release-test MODE`); nothing was written")
    ui.experimenter(f"warning: {names} would drive a released stylus with zero device damping; running it because "
                    "the protocol sets safety.allow_active_modes: true")


def start_streams(opts, p, pid: str, ui: SessionUI):
    """The session's LSL outlets and recorded inlets (docs/lsl.md), or a do-nothing stand-in."""
    from softnash_study.session.streaming import SessionStreams

    enabled = opts.lsl if opts.lsl is not None else bool(p.lsl is not None and p.lsl.enabled)
    streams = SessionStreams.start(enabled=enabled, protocol=p, participant=pid, blind=ui.blind, wait=opts.lsl_wait,
                                   say=ui.experimenter)
    ui.streams = streams if streams.enabled else None
    return streams


def start_display(opts, p, hardware: bool, mouse: bool, ui: SessionUI):
    """The participant window: on for hardware and the mouse unless --no-display.  On the
    Omega.6 a missing screen is refused (``--no-display`` runs without one)."""
    want = opts.display if opts.display is not None else (hardware or mouse)
    if not want:
        return None
    required = bool(opts.display) or hardware
    hint = "; pass --no-display to run the Omega.6 without a participant screen" if hardware and not opts.display else ""
    try:
        from softnash_study.display import DisplayClient, DisplayUnavailable, display_available
    except ImportError as exc:
        if required:
            raise InputError(f"--display: the display extra is not installed ({exc}); "
                             f"pip install -e '.[display]'{hint}") from None
        ui.experimenter(f"Warning: no participant display ({exc})")
        return None
    ok, why = display_available()
    if not ok:
        if required:
            raise InputError(f"--display: no screen available ({why}){hint}")
        ui.experimenter(f"Warning: no participant display: {why}")
        return None
    try:
        return DisplayClient.start(workspace_min=p.safety.workspace.min_m, workspace_max=p.safety.workspace.max_m,
                                   fullscreen=opts.fullscreen, screen=opts.screen)
    except DisplayUnavailable as exc:
        if opts.display:
            raise
        if required:
            raise InputError(f"--display: {exc}{hint}") from None
        ui.experimenter(f"Warning: no participant display: {exc}")
        return None
