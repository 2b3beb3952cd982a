"""The one registry of device backends, and their construction from a protocol.

Each backend is one module with one :class:`~softnash_study.devices.base.Device`
subclass, listed once in :data:`BACKENDS` and imported only when chosen (no vendor SDK
is loaded for the simulator).  The protocol schema's ``device.backend`` choices and
force limits and the ``--device`` help all derive from this table.  A backend whose
module or class does not load raises :class:`~softnash_study.errors.BackendUnavailable`
(one line, exit 4); an unknown name is an :class:`~softnash_study.errors.InputError`
(exit 2).

:func:`make_device` builds an unopened device from the protocol (its force bound and its
``device.<backend>`` block) through the backend's own ``from_protocol``: the caller names
the backend and the participant, never a backend's constructor arguments.
"""

from __future__ import annotations

import importlib
from typing import Any, NamedTuple, Optional

from softnash_study.errors import BackendUnavailable, InputError

__all__ = ["BACKENDS", "BACKEND_NAMES", "Backend", "OMEGA6_MAX_FORCE_N", "backend", "backend_help", "device_class",
           "make_device", "open_device"]

#: The Omega.6's continuous translational force (Force Dimension data sheet: 12.0 N).
OMEGA6_MAX_FORCE_N = 12.0


class Backend(NamedTuple):
    """One registered backend."""

    target: str  # "module:Class", imported only when chosen
    #: the largest ``safety.max_force_N`` a protocol may ask of it; the simulator and the mouse have no
    #: physical limit and use the Omega.6's, so that a protocol piloted on them is valid on the device
    max_force_N: float
    #: a physical device renders the force (sessions run in real time with the participant window by default)
    physical: bool = False
    #: the backend reads its input from the participant window, which the session then opens
    needs_display: bool = False


BACKENDS: dict[str, Backend] = {
    "sim": Backend("softnash_study.devices.sim:SimDevice", OMEGA6_MAX_FORCE_N),
    "omega6": Backend("softnash_study.devices.omega:Omega6Device", OMEGA6_MAX_FORCE_N, physical=True),
    "mouse": Backend("softnash_study.devices.mouse:MouseDevice", OMEGA6_MAX_FORCE_N, needs_display=True),
}
BACKEND_NAMES: tuple[str, ...] = tuple(BACKENDS)


def backend_help() -> str:
    """``sim, omega6 or mouse``: the registered names, for option help texts."""
    names = list(BACKENDS)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def backend(name: str) -> Backend:
    """The registry entry of ``name`` (an unknown name is an InputError naming ``--device``)."""
    try:
        return BACKENDS[name]
    except KeyError:
        raise InputError(f"--device: unknown backend {name!r}, choose one of {', '.join(BACKENDS)}") from None


def device_class(name: str) -> type:
    """Import and return the backend class registered under ``name``."""
    module, _, cls = backend(name).target.partition(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise BackendUnavailable(f"--device {name}: the backend cannot be loaded ({type(exc).__name__}: {exc})") from None


def make_device(name: str, protocol: Any = None, *, participant: Optional[str] = None, display: Any = None,
                max_force_N: Optional[float] = None, opening: Any = None):
    """An unopened device of backend ``name`` configured from ``protocol``.

    ``participant`` (the ID) serves the simulator, which draws its simulated participant from it;
    ``display`` the mouse, whose pointer lives in the participant window; ``opening``
    (:class:`~softnash_study.devices.base.OpenPolicy`) what a participant session asks of a physical
    device when it opens.  A backend ignores what it has no use for.
    """
    return device_class(name).from_protocol(protocol, participant=participant, display=display,
                                            max_force_N=max_force_N, opening=opening)


def open_device(name: str, **settings: Any):
    """Create the backend ``name`` with constructor ``settings`` and open it."""
    return device_class(name)(**settings).open()
