"""What softnash puts on the Lab Streaming Layer: stream names, channels, units, metadata.

Two outlets exist for the whole session (see docs/lsl.md):

* ``softnash-samples``: type ``Haptics``, nominal rate = the servo rate, ``float32``,
  16 channels (below), one sample per servo step, stamped with the LSL time at which
  that step's position was read (the HDF5 ``timestamps`` of the same step).
* ``softnash-markers``: type ``Markers``, irregular rate, one ``string`` channel; each
  sample is a JSON object ``{"event": ..., ...}`` (the events are listed in docs/lsl.md).

The channel metadata follows the XDF meta-data conventions
(``desc/channels/channel/{label, unit, type}``, ``desc/acquisition``).
"""

from __future__ import annotations

from typing import NamedTuple

_LOADED = None


def load_pylsl():
    """Import pylsl with liblsl's console log off (its INFO lines would land on the experimenter's console).

    The configuration must be set before liblsl's first call in this process, so every
    softnash module gets pylsl through here.  Raises ``ImportError`` when pylsl is missing.
    """
    global _LOADED
    if _LOADED is None:
        import pylsl

        try:
            pylsl.set_config_content("[log]\nlevel = -3\n")
        except Exception:  # an older liblsl without the call, or already initialised: logs stay on
            pass
        _LOADED = pylsl
    return _LOADED

SAMPLES_NAME = "softnash-samples"
SAMPLES_TYPE = "Haptics"
MARKERS_NAME = "softnash-markers"
MARKERS_TYPE = "Markers"


class Channel(NamedTuple):
    label: str
    unit: str
    type: str


def _xyz(prefix: str, unit: str, kind: str) -> list[Channel]:
    return [Channel(f"{prefix}_{a}", unit, kind) for a in "xyz"]


#: the samples stream's channels, in order (the ring row adds the timestamp in front)
CHANNELS: tuple[Channel, ...] = tuple(
    _xyz("position", "meters", "Position")
    + _xyz("velocity", "meters_per_second", "Velocity")
    + _xyz("target", "meters", "Position")
    + _xyz("force", "newtons", "Force")
    + _xyz("human_command", "newtons", "Force")
    + [Channel("flags", "bitmask", "Status")]
)
N_CHANNELS = len(CHANNELS)
#: ring row: [timestamp, channels...]
ROW_WIDTH = 1 + N_CHANNELS


def samples_info(pylsl, *, rate_hz: float, source_id: str, study: str, participant: str, blind: bool):
    """The ``StreamInfo`` of ``softnash-samples`` with its channel description."""
    info = pylsl.StreamInfo(SAMPLES_NAME, SAMPLES_TYPE, N_CHANNELS, float(rate_hz), "float32", source_id)
    desc = info.desc()
    chans = desc.append_child("channels")
    for ch in CHANNELS:
        c = chans.append_child("channel")
        c.append_child_value("label", ch.label)
        c.append_child_value("unit", ch.unit)
        c.append_child_value("type", ch.type)
    acq = desc.append_child("acquisition")
    acq.append_child_value("manufacturer", "softnash-study")
    acq.append_child_value("model", "servo loop")
    meta = desc.append_child("softnash")
    meta.append_child_value("study", study)
    meta.append_child_value("participant", participant)
    meta.append_child_value("blind", "true" if blind else "false")
    meta.append_child_value("flags", "bit 1 clipped, 2 late, 4 fault, 8 fading, 16 deviating (simulator); docs/data-format.md")
    meta.append_child_value("timestamps", "LSL local_clock at the moment the step's position was read (= HDF5 timestamps)")
    return info


def markers_info(pylsl, *, source_id: str, study: str, participant: str):
    """The ``StreamInfo`` of ``softnash-markers`` (irregular rate, one string channel)."""
    info = pylsl.StreamInfo(MARKERS_NAME, MARKERS_TYPE, 1, pylsl.IRREGULAR_RATE, "string", source_id)
    desc = info.desc()
    c = desc.append_child("channels").append_child("channel")
    c.append_child_value("label", "event")
    c.append_child_value("type", "Marker")
    c.append_child_value("format", "JSON object with key 'event'")
    meta = desc.append_child("softnash")
    meta.append_child_value("study", study)
    meta.append_child_value("participant", participant)
    return info
