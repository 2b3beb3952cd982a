"""Time-domain passivity of the fixture (Hannaford and Ryu 2002), the Python side of the kernel's observer.

The observer and the controller run inside the compiled servo step
(:func:`softnash_study.servo.kernel.passivity_book`, :func:`~softnash_study.servo.kernel.passivity_act`),
per axis, at the servo rate, for the simulator and the hardware loop alike.  The equations and the
sign convention are in docs/controller.md, section 10.  This module names the modes, allocates the
observer's state and turns it into a trial's attributes.
"""

from __future__ import annotations

import numpy as np

from softnash_study.records import FLAG_PASSIVITY_ACTIVE, FLAG_PASSIVITY_NEGATIVE
from softnash_study.servo.kernel import (PO_DISSIPATED, PO_E, PO_E_MIN, PO_FPC_PEAK, PO_ROWS, PO_W_DEVICE)

#: ``safety.passivity`` -> the kernel's ``pmode``
MODES = {"off": 0, "observe": 1, "control": 2}


def passivity_mode(name: str) -> int:
    try:
        return MODES[name]
    except KeyError:
        raise ValueError(f"passivity: expected one of {', '.join(MODES)}, got {name!r}") from None


def new_state(B: int) -> np.ndarray:
    """Zeroed observer state ``(B, PO_ROWS, 3)``: nothing booked, no force held yet."""
    return np.zeros((B, PO_ROWS, 3))


def trial_attrs(mode: str, po: np.ndarray, flags: np.ndarray) -> dict:
    """Per-trial attributes from one member's state ``po`` ``(PO_ROWS, 3)`` and its recorded ``flags``.

    ``passivity_energy_into_device_J``: ``sum_k F_{k-1} . (p_k - p_{k-1})``, the energy the fixture put
    into the device (positive: into the handle); ``passivity_observer_J`` and ``..._min_J`` per axis:
    the observer's energy (positive: the fixture took in more than it gave out, relative to the target);
    the counts of flagged samples; with ``control``, the energy its damping dissipated per axis and its
    peak force per axis.
    """
    if mode == "off":
        return {"passivity": "off"}
    out = {
        "passivity": mode,
        "passivity_energy_into_device_J": float(po[PO_W_DEVICE].sum()),
        "passivity_observer_J": po[PO_E].copy(),
        "passivity_observer_min_J": po[PO_E_MIN].copy(),
        "passivity_negative_samples": int(np.count_nonzero(flags & FLAG_PASSIVITY_NEGATIVE)),
    }
    if mode == "control":
        out["passivity_control_samples"] = int(np.count_nonzero(flags & FLAG_PASSIVITY_ACTIVE))
        out["passivity_dissipated_J"] = po[PO_DISSIPATED].copy()
        out["passivity_control_peak_N"] = po[PO_FPC_PEAK].copy()
    return out
