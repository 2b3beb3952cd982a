"""In-memory records shared by the servo loop, storage, export and analysis.

A :class:`TrialRecord` is what one trial produces (samples + attributes); a
:class:`QuestionnaireResult` is one administered questionnaire.  The HDF5 layout
(:mod:`softnash_study.storage`) stores exactly these.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEMA_VERSION = 1

# Per-sample status flags (bit field, dataset ``flags``, uint8).
FLAG_CLIPPED = 1  # ||F|| was clipped to safety.max_force_N
FLAG_LATE = 2  # the step was late beyond safety.watchdog_late_s: zero force sent
FLAG_FAULT = 4  # non-finite value, velocity limit, or device error: zero force, trial aborted
FLAG_FADING = 8  # inside the fade-in or fade-out window
FLAG_DEVIATING = 16  # simulator ground truth: the simulated participant aims off the target on purpose
FLAG_SATURATED = 32  # the device answered DHD_MOTOR_SATURATED: it applied less force than `force` records
FLAG_PASSIVITY_NEGATIVE = 64  # passivity observer: the fixture has given out more energy than it took in
FLAG_PASSIVITY_ACTIVE = 128  # passivity controller: damping added to this step's force
FLAG_NAMES = {FLAG_CLIPPED: "clipped", FLAG_LATE: "late", FLAG_FAULT: "fault", FLAG_FADING: "fading",
              FLAG_DEVIATING: "deviating", FLAG_SATURATED: "saturated", FLAG_PASSIVITY_NEGATIVE: "passivity_negative",
              FLAG_PASSIVITY_ACTIVE: "passivity_control"}

#: name -> (trailing shape, unit, description); time on axis 0
SAMPLE_FIELDS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "time": ((), "s", "nominal sample time k / sample_rate_hz since the start of the trial"),
    "timestamps": ((), "s", "monotonic clock when the device was read (SimDevice: its clock since open; study simulator: the nominal time)"),
    "position": ((3,), "m", "stylus position p, device frame"),
    "velocity": ((3,), "m/s", "stylus velocity p'"),
    "target": ((3,), "m", "target position q"),
    "target_velocity": ((3,), "m/s", "target velocity q'"),
    "force": ((3,), "N", "assistive force actually sent to the device (after clip, fade, watchdog)"),
    "force_command": ((3,), "N", "controller output F = G [p-q; p'-q'; p'] before the safety layer"),
    "human_command": ((3,), "N", "human command u_h = human_command_gain * stylus velocity"),
    "flags": ((), "1", "status bits: 1 clipped, 2 late, 4 fault, 8 fading, 16 deviating (simulator), "
                            "32 saturated (device), 64 passivity observer negative, 128 passivity controller active"),
}
#: optional fields of devices that report them (the Omega.6)
DEVICE_FIELDS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "orientation": ((3,), "rad", "handle (wrist) orientation, read with the position (dhdGetPositionAndOrientationRad)"),
    "button": ((), "1", "handle button state at the read (dhdGetButton(0)): 1 pressed"),
}
#: optional simulator-only fields
SIM_FIELDS: dict[str, tuple[tuple[int, ...], str, str]] = {
    "human_force": ((3,), "N", "simulated participant's force on the stylus (voluntary + passive arm)"),
}


#: datasets of an external stream recorded into a trial (``/trials/<key>/external/<name>/``): name -> (unit, description)
EXTERNAL_FIELDS: dict[str, tuple[str, str]] = {
    "data": ("", "the stream's samples, one row per sample, in its own channel format (channel_labels attribute)"),
    "time": ("s", "trial clock: LSL time of the sample minus the LSL time of the trial's first servo sample"),
    "timestamps": ("s", "LSL local clock of this machine (source_timestamps + clock offset)"),
    "source_timestamps": ("s", "the sender's time stamps, on its own LSL clock"),
    "clock_offsets": ("s", "(local time, offset) pairs measured with LSL time_correction during the trial"),
}


@dataclass
class ExternalStream:
    """One external (LSL) stream's samples during one trial; see docs/lsl.md."""

    data: np.ndarray  # (n, channels)
    time: np.ndarray  # (n,) trial clock, s
    timestamps: np.ndarray  # (n,) local LSL clock, s
    source_timestamps: np.ndarray  # (n,) sender's clock, s
    clock_offsets: np.ndarray  # (k, 2)
    attrs: dict[str, Any] = field(default_factory=dict)  # name, type, source_id, channel_labels, ...

    @property
    def n_samples(self) -> int:
        return int(self.time.shape[0])


@dataclass
class TrialRecord:
    trial_index: int  # 1-based position in the schedule
    mode: str
    kind: str  # softnash | classic | none
    tau: float  # NaN where not applicable
    seed: int
    complete: bool
    started: str  # ISO 8601 with timezone
    ended: str
    sample_rate_hz: float
    samples: dict[str, np.ndarray]
    attrs: dict[str, Any] = field(default_factory=dict)  # timing summary, abort_reason, ...
    external: dict[str, ExternalStream] = field(default_factory=dict)  # LSL streams recorded during the trial

    @property
    def key(self) -> str:
        return trial_key(self.trial_index, self.mode)

    @property
    def n_samples(self) -> int:
        return int(self.samples["time"].shape[0])


@dataclass
class QuestionnaireResult:
    name: str  # 'soas', 'tlx', ...
    item_ids: list[str]
    values: list[int]  # raw responses, in item order (before reversal)
    response_times_s: list[float]
    score: float  # scored summary (SoAS: mean after reversal; TLX: unweighted mean)
    scripted: bool  # answers came from --answers, not from a person at the terminal
    complete: bool = True
    reverse_scored: list[bool] = field(default_factory=list)
    attrs: dict[str, Any] = field(default_factory=dict)


def trial_key(trial_index: int, mode: str) -> str:
    """``/trials/<NN>_<MODE>`` group name: NN is the 1-based schedule position, zero-padded to 2 digits."""
    return f"{trial_index:02d}_{mode}"
