"""External LSL streams (EMG, EEG, eye tracker ...) recorded into each trial.

Runs inside the LSL process (``lsl/process.py``): every inlet is pulled continuously
(so liblsl's buffer never overflows) into a buffer that the session empties at each
trial start and reads out at each trial end.

Clocks.  A remote sample's time stamp ``t_src`` is on the *sender's* LSL clock.  LSL
estimates the offset ``o`` with ``inlet.time_correction()`` (NTP-like exchange, precision
about 0.2 ms), measured here once a second::

    t_local = t_src + o(t_local)                  (o interpolated linearly between measurements)
    t_trial = t_local - t0                        (t0 = LSL time of the trial's first servo sample)

so ``external/<name>/time`` is on the same axis as the trial's ``time`` dataset.  The
raw ``t_src``, and every ``(t_local, o)`` pair measured during the trial, are stored too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

OFFSET_EVERY_S = 1.0  # how often the clock offset is re-measured
MAX_PULL = 8192  # samples per pull_chunk call
#: at a trial's end, how long to wait for samples stamped before its last servo sample that are
#: still in flight (network and the sender's chunking); irregular streams wait IRREGULAR_WAIT_S
LATE_WAIT_S = 0.5
IRREGULAR_WAIT_S = 0.05


@dataclass(frozen=True)
class StreamSpec:
    """One stream to record, resolved by name and/or type (at least one)."""

    name: Optional[str] = None
    type: Optional[str] = None
    required: bool = True

    @property
    def label(self) -> str:
        parts = [f"name={self.name!r}" if self.name else "", f"type={self.type!r}" if self.type else ""]
        return " ".join(p for p in parts if p)

    def predicate(self) -> str:
        """The XPath predicate that ``resolve_bypred`` takes."""
        terms = []
        if self.name:
            terms.append(f"name='{self.name}'")
        if self.type:
            terms.append(f"type='{self.type}'")
        return " and ".join(terms)


@dataclass
class ExternalTrialData:
    """One external stream's samples during one trial (sent back to the session)."""

    name: str
    type: str
    source_id: str
    hostname: str
    nominal_rate_hz: float
    channel_format: str
    channel_labels: list[str]
    info_xml: str
    data: np.ndarray  # (n, channels) in the stream's dtype (str for string streams)
    source_timestamps: np.ndarray  # (n,) t_src, s
    local_timestamps: np.ndarray  # (n,) t_local, s
    time: np.ndarray  # (n,) t_trial, s
    clock_offsets: np.ndarray  # (k, 2): (t_local, offset o) measured during the trial
    lost: bool = False  # the source was lost during the trial

    def attrs(self) -> dict[str, Any]:
        return {"name": self.name, "type": self.type, "source_id": self.source_id, "hostname": self.hostname,
                "nominal_rate_hz": self.nominal_rate_hz, "channel_format": self.channel_format,
                "channel_labels": ",".join(self.channel_labels), "source_lost": bool(self.lost),
                "n_samples": int(self.data.shape[0])}


_FORMATS = {1: "float32", 2: "double64", 3: "string", 4: "int32", 5: "int16", 6: "int8", 7: "int64"}


def _labels(info) -> list[str]:
    out = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty() and len(out) < info.channel_count():
        out.append(ch.child_value("label") or f"ch{len(out)}")
        ch = ch.next_sibling()
    out += [f"ch{i}" for i in range(len(out), info.channel_count())]
    return out


class InletBuffer:
    """A continuously pulled inlet, with the samples since :meth:`clear` and the clock offsets."""

    def __init__(self, pylsl, info):
        self._pylsl = pylsl
        self.inlet = pylsl.StreamInlet(info, max_buflen=360, recover=True)
        full = self.inlet.info(timeout=5.0)
        self.name, self.type = full.name(), full.type()
        self.source_id, self.hostname = full.source_id(), full.hostname()
        self.nominal_rate_hz = float(full.nominal_srate())
        self.format = _FORMATS.get(full.channel_format(), str(full.channel_format()))
        self.labels = _labels(full)
        self.xml = full.as_xml()
        self.n_channels = full.channel_count()
        self.inlet.open_stream(timeout=5.0)
        self._data: list[np.ndarray] = []
        self._ts: list[np.ndarray] = []
        self.offsets: list[tuple[float, float]] = []
        self._next_offset = 0.0
        self.lost = False
        self.measure_offset(timeout=2.0)

    def measure_offset(self, timeout: float = 0.0) -> None:
        try:
            o = self.inlet.time_correction(timeout=max(timeout, 0.05))
        except Exception:  # LostError / TimeoutError: keep the last one
            return
        now = self._pylsl.local_clock()
        self.offsets.append((now, float(o)))
        self._next_offset = now + OFFSET_EVERY_S

    def pull(self) -> None:
        """Move every sample waiting in liblsl's buffer into ours (never blocks)."""
        if self._pylsl.local_clock() >= self._next_offset:
            self.measure_offset()
        while True:
            try:
                data, ts = self.inlet.pull_chunk(timeout=0.0, max_samples=MAX_PULL, as_numpy=True)
            except Exception:  # LostError: the source is gone (it may come back: recover=True)
                self.lost = True
                return
            if ts is None or len(ts) == 0:
                return
            if self.format == "string":
                data = np.vectorize(lambda b: b.decode("utf-8", "replace") if isinstance(b, bytes) else str(b),
                                    otypes=[object])(np.asarray(data, dtype=object))
            self._data.append(np.asarray(data).reshape(len(ts), self.n_channels))
            self._ts.append(np.asarray(ts, dtype=np.float64))
            if len(ts) < MAX_PULL:
                return

    def clear(self) -> None:
        """Forget what was pulled so far (a trial starts); keep the latest clock offset."""
        self.pull()
        self._data.clear()
        self._ts.clear()
        self.offsets = self.offsets[-1:]
        self.lost = False

    def collect(self, t0: float, t1: float) -> ExternalTrialData:
        """The samples whose local time lies in ``[t0, t1]``, on the trial clock ``t - t0``.

        Samples stamped before ``t1`` may still be on their way: a regular stream is pulled
        until one stamped after ``t1`` has arrived (at most :data:`LATE_WAIT_S`).
        """
        self.measure_offset(timeout=0.5)
        clock = self._pylsl.local_clock
        deadline = clock() + (LATE_WAIT_S if self.nominal_rate_hz > 0 else IRREGULAR_WAIT_S)
        while True:
            self.pull()
            latest = self._ts[-1][-1] + self.offsets[-1][1] if self._ts and self.offsets else -np.inf
            if latest > t1 or self.lost or clock() >= deadline:
                break
            time.sleep(0.002)
        if self._ts:
            ts = np.concatenate(self._ts)
            data = np.concatenate(self._data)
        else:
            ts = np.empty(0)
            data = np.empty((0, self.n_channels), dtype=object if self.format == "string" else np.float64)
        off = np.array(self.offsets, dtype=np.float64).reshape(-1, 2)
        if off.shape[0] == 0:
            off = np.zeros((1, 2))
        # o(t_local): the offset is nearly constant; interpolating against t_src + o0 is exact enough (< 1 us)
        approx_local = ts + off[-1, 1]
        local = ts + np.interp(approx_local, off[:, 0], off[:, 1])
        keep = (local >= t0) & (local <= t1)
        if self.format == "string":
            data = data.astype(str)
        return ExternalTrialData(name=self.name, type=self.type, source_id=self.source_id, hostname=self.hostname,
                                 nominal_rate_hz=self.nominal_rate_hz, channel_format=self.format,
                                 channel_labels=self.labels, info_xml=self.xml, data=data[keep],
                                 source_timestamps=ts[keep], local_timestamps=local[keep], time=local[keep] - t0,
                                 clock_offsets=off, lost=self.lost)


def resolve(pylsl, specs: list[StreamSpec], *, timeout_s: float) -> tuple[list[Any], list[StreamSpec]]:
    """Resolve each spec within ``timeout_s`` (shared); return (infos found, specs not found)."""
    found, missing = [], []
    deadline = pylsl.local_clock() + timeout_s
    for spec in specs:
        left = max(0.2, deadline - pylsl.local_clock())
        infos = pylsl.resolve_bypred(spec.predicate(), minimum=1, timeout=left)
        if infos:
            found.append(infos[0])
        else:
            missing.append(spec)
    return found, missing
