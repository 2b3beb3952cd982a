"""The LSL service on localhost with real liblsl: ring, outlets, markers, recorded inlets."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl")

from softnash_study.lsl import LslStreams, StreamSpec, StreamsNotFound  # noqa: E402
from softnash_study.lsl.ring import SampleRing  # noqa: E402
from softnash_study.lsl.streams import CHANNELS, MARKERS_NAME, SAMPLES_NAME  # noqa: E402


def test_ring_keeps_order_wraps_and_counts_lost_rows():
    ring = SampleRing(width=3, capacity=8)
    try:
        a = np.arange(20.0)
        b = np.stack([a * 10, a * 100], axis=1)
        last = 0
        got = []
        for k0 in range(0, 20, 5):  # four writes of 5 rows through a ring of 8: wraps every time
            ring.write_columns((a, b), k0, k0 + 5)
            r = ring.read_new(last)
            last = r.next_index
            assert r.lost == 0
            got.append(r.rows)
        rows = np.concatenate(got)
        np.testing.assert_array_equal(rows[:, 0], a)
        np.testing.assert_array_equal(rows[:, 1:], b)
        # a reader that falls behind by more than the capacity loses exactly the overwritten rows
        ring.write_columns((a, b), 0, 5)
        ring.write_columns((a, b), 5, 10)
        r = ring.read_new(last)
        assert r.lost == 2 and len(r.rows) == 8
        np.testing.assert_array_equal(r.rows[:, 0], a[2:10])
    finally:
        ring.close()


def _inlet(name: str, timeout: float = 10.0):
    infos = pylsl.resolve_byprop("name", name, timeout=timeout)
    assert infos, f"{name} not found"
    inlet = pylsl.StreamInlet(infos[0], max_buflen=60)
    inlet.open_stream(timeout=5.0)
    return inlet


def test_samples_and_markers_arrive_with_the_given_timestamps():
    lsl = LslStreams.start(rate_hz=1000.0, study="T", participant="P01", blind=False)
    try:
        s_in = _inlet(SAMPLES_NAME)
        m_in = _inlet(MARKERS_NAME)
        info = s_in.info(timeout=5.0)
        assert info.channel_count() == len(CHANNELS) == 16 and info.nominal_srate() == 1000.0
        ch = info.desc().child("channels").child("channel")
        assert ch.child_value("label") == "position_x" and ch.child_value("unit") == "meters"
        n = 2000
        ts = pylsl.local_clock() + np.arange(n) * 1e-3
        pos = np.random.default_rng(1).normal(size=(n, 3))
        flags = (np.arange(n) % 3).astype(np.uint8)
        zeros = np.zeros((n, 3))
        lsl.begin_trial(n, time.monotonic)
        lsl.marker("trial_start", trial=1, mode="NASH_2")
        for k0 in range(0, n, 10):
            lsl.push_block(k0, k0 + 10, ts, pos, zeros, pos * 2, zeros, zeros, flags)
        lsl.marker("trial_end", trial=1, complete=True)
        assert lsl.sync()["rows_pushed"] == n
        data, stamps = [], []
        deadline = time.monotonic() + 10
        while sum(len(s) for s in stamps) < n and time.monotonic() < deadline:
            d, t = s_in.pull_chunk(timeout=0.5, max_samples=4096, as_numpy=True)
            if len(t):
                data.append(d)
                stamps.append(t)
        data, stamps = np.concatenate(data), np.concatenate(stamps)
        assert len(stamps) == n
        # the LSL time stamp of each sample is the device time stamp on the LSL clock (offset ~0 on Linux)
        assert np.max(np.abs(stamps - ts - lsl._offset)) < 1e-6
        assert abs(lsl._offset) < 1e-3
        np.testing.assert_allclose(data[:, 0:3], pos, rtol=1e-6, atol=1e-6)  # float32 stream
        np.testing.assert_allclose(data[:, 6:9], 2 * pos, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(data[:, 15], flags)
        events = []
        while len(events) < 2:
            s, t = m_in.pull_sample(timeout=5.0)
            assert s is not None
            events.append(json.loads(s[0]))
        assert [e["event"] for e in events] == ["trial_start", "trial_end"]
        assert events[0]["mode"] == "NASH_2" and events[1]["complete"] is True
    finally:
        stats = lsl.close()
    assert stats["rows_lost"] == 0


def _emg_outlet(name: str, stop: threading.Event, rate: float = 2000.0, channels: int = 8):
    info = pylsl.StreamInfo(name, "EMG", channels, rate, "float32", f"{name}-uid")
    outlet = pylsl.StreamOutlet(info)
    t0 = pylsl.local_clock()
    k = 0
    while not stop.is_set():
        now = pylsl.local_clock()
        due = int((now - t0) * rate)
        if due > k:
            stamps = t0 + np.arange(k, due) / rate
            block = np.repeat((stamps - t0)[:, None], channels, axis=1).astype(np.float32)  # value = own time
            outlet.push_chunk(block, timestamp=stamps.tolist())
            k = due
        time.sleep(0.002)


def test_external_stream_is_recorded_on_the_trial_clock():
    stop = threading.Event()
    name = "fake-emg-test"
    th = threading.Thread(target=_emg_outlet, args=(name, stop), daemon=True)
    th.start()
    lsl = LslStreams.start(rate_hz=1000.0, study="T", participant="P02", blind=True)
    try:
        assert lsl.record([StreamSpec(name=name, type="EMG")], timeout_s=10.0) == []
        lsl.begin_trial(1000, time.monotonic)
        t0 = time.monotonic()
        time.sleep(0.5)
        t1 = time.monotonic()
        (ext,) = lsl.end_trial(t0, t1)
    finally:
        lsl.close()
        stop.set()
        th.join(2)
    assert ext.name == name and ext.type == "EMG" and ext.data.shape[1] == 8
    assert 0.9 * (t1 - t0) * 2000 < ext.data.shape[0] <= (t1 - t0) * 2000 + 2
    assert ext.time[0] >= 0 and ext.time[-1] <= t1 - t0 + 1e-9
    assert np.all(np.diff(ext.time) > 0)
    # same clock on one machine: the mapped local time equals the sender's stamp to well within 2 ms
    assert np.max(np.abs(ext.local_timestamps - ext.source_timestamps)) < 2e-3
    assert ext.clock_offsets.shape[1] == 2 and ext.clock_offsets.shape[0] >= 1


def test_missing_required_stream_refuses_with_its_name():
    lsl = LslStreams.start(rate_hz=1000.0, study="T", participant="P03", blind=False)
    try:
        with pytest.raises(StreamsNotFound, match="no-such-amp"):
            lsl.record([StreamSpec(name="no-such-amp")], timeout_s=0.5)
        assert lsl.record([StreamSpec(name="no-such-amp")], timeout_s=0.5, wait=False) == ["name='no-such-amp'"]
    finally:
        lsl.close()


def test_a_marker_reaches_a_recorder_that_connects_late_only_after_waiting_for_it():
    """liblsl delivers a sample only to inlets connected when it is pushed: wait_for_recorder is what
    keeps session_start in a recording whose inlet opens after the outlets appear."""
    lsl = LslStreams.start(rate_hz=1000.0, study="T", participant="P09", blind=False)
    try:
        assert not lsl.recorder_connected()
        t0 = time.monotonic()
        assert lsl.wait_for_recorder(0.3) is False
        assert time.monotonic() - t0 >= 0.3
        box = {}
        late = threading.Thread(target=lambda: (time.sleep(1.0), box.setdefault("inlet", _inlet(MARKERS_NAME))))
        late.start()
        assert lsl.wait_for_recorder(30.0) is True  # returns once the late inlet is open
        lsl.marker("session_start", study="T")
        late.join()
        got, deadline = [], time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            got, _ = box["inlet"].pull_chunk(timeout=0.2)
        assert [json.loads(m[0])["event"] for m in got] == ["session_start"]
    finally:
        lsl.close()
