"""``softnash run --lsl`` end to end on localhost with real liblsl (issue: LSL).

The session runs as a user runs it (the CLI in a subprocess, real time, simulator);
this test process is the lab's other software: a pylsl inlet on ``softnash-samples``
and ``softnash-markers``, and a fake 2 kHz 8-channel EMG amplifier whose stream the
session records into every trial.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl")

from softnash_study import storage  # noqa: E402
from xdf_writer import write_xdf  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "protocols" / "quick.yaml"
ANSWERS = ROOT / "protocols" / "answers-example.yaml"
EMG_RATE = 2000.0


def lsl_protocol(folder: Path, record: str) -> Path:
    text = QUICK.read_text()
    for key, value in (("duration_s", "1.5"), ("fade_in_s", "0.2"), ("fade_out_s", "0.2"), ("countdown_s", "2")):
        text, n = re.subn(rf"^(  {key}:)\s*[^#\n]*", rf"\g<1> {value}  ", text, count=1, flags=re.M)
        assert n == 1, key
    text += f"\nlsl:\n  wait_s: 10\n  record:\n{record}"
    path = folder / "lsl.yaml"
    path.write_text(text)
    return path


class FakeEmg(threading.Thread):
    """An 8-channel EMG outlet at 2 kHz; every channel carries the sample's own LSL time minus ``t0``."""

    def __init__(self, name: str):
        super().__init__(daemon=True)
        self.name_ = name
        self.stop = threading.Event()
        info = pylsl.StreamInfo(name, "EMG", 8, EMG_RATE, "float32", f"{name}-src")
        ch = info.desc().append_child("channels")
        for i in range(8):
            c = ch.append_child("channel")
            c.append_child_value("label", f"emg{i + 1}")
            c.append_child_value("unit", "microvolts")
        self.outlet = pylsl.StreamOutlet(info)
        self.t0 = pylsl.local_clock()

    def run(self):
        k = 0
        while not self.stop.is_set():
            due = int((pylsl.local_clock() - self.t0) * EMG_RATE)
            if due > k:
                stamps = self.t0 + np.arange(k, due) / EMG_RATE
                block = np.repeat((stamps - self.t0)[:, None], 8, axis=1).astype(np.float32)
                self.outlet.push_chunk(block, timestamp=stamps.tolist())
                k = due
            time.sleep(0.002)


class Listener(threading.Thread):
    """The lab's recorder: inlets on softnash-samples, softnash-markers and the EMG, pulled until stopped."""

    def __init__(self, emg_name: str):
        super().__init__(daemon=True)
        self.stop = threading.Event()
        self.ready = threading.Event()
        self.emg_name = emg_name
        self.got = {"samples": ([], []), "markers": ([], []), "emg": ([], [])}
        self.infos = {}
        self.error = None

    def run(self):
        try:
            inlets = {}
            # this session's outlets only (another test's may linger): source_id names the participant
            mine = "starts-with(source_id,'softnash-L01-')"
            for key, pred in (("samples", f"name='softnash-samples' and {mine}"),
                              ("markers", f"name='softnash-markers' and {mine}"), ("emg", f"name='{self.emg_name}'")):
                infos = pylsl.resolve_bypred(pred, timeout=90)
                name = pred
                assert infos, f"{name} never appeared"
                inlet = pylsl.StreamInlet(infos[0], max_buflen=120)
                inlet.open_stream(timeout=10)
                inlets[key] = inlet
                self.infos[key] = inlet.info(timeout=5)
            self.ready.set()
            while True:
                stopping = self.stop.is_set()
                for key, inlet in inlets.items():
                    d, t = inlet.pull_chunk(timeout=0.0, max_samples=20000)
                    if t:
                        self.got[key][0].extend(d)
                        self.got[key][1].extend(t)
                if stopping:
                    return
                time.sleep(0.01)
        except BaseException as exc:  # reported by the test
            self.error = exc
            self.ready.set()


def test_run_with_lsl_streams_everything_and_records_the_emg(tmp_path):
    emg_name = f"fake-emg-{uuid.uuid4().hex[:6]}"
    emg = FakeEmg(emg_name)
    emg.start()
    listener = Listener(emg_name)
    listener.start()
    proto = lsl_protocol(tmp_path, f"    - {{name: {emg_name}, type: EMG}}\n")
    cmd = [sys.executable, "-m", "softnash_study", "run", str(proto), "--participant", "L01", "--device", "sim", "--pilot",
           "--answers", str(ANSWERS), "--data", str(tmp_path / "data"), "--realtime", "--no-display"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=240)
    time.sleep(1.0)  # the last chunks are in flight
    listener.stop.set()
    listener.join(10)
    emg.stop.set()
    emg.join(5)
    assert proc.returncode == 0, proc.stderr
    assert listener.error is None, listener.error
    assert "LSL: streaming softnash-samples and softnash-markers" in proc.stderr and emg_name in proc.stderr

    path = tmp_path / "data" / "L01.h5"
    assert storage.verify_file(path) == []
    data = storage.read_participant(path)
    assert len(data.trials) == 3
    s_vals = np.asarray(listener.got["samples"][0], dtype=np.float64)
    s_ts = np.asarray(listener.got["samples"][1])
    assert np.all(np.diff(s_ts) > 0), "softnash-samples out of order"
    for t in data.trials:
        smp = t.load_samples(["timestamps", "position", "force", "flags"])
        lsl_t = smp["timestamps"] + t.attrs["lsl_clock_offset_s"]
        sel = (s_ts >= lsl_t[0] - 1e-4) & (s_ts <= lsl_t[-1] + 1e-4)
        # at least 99 % of the trial's samples arrived (all of them, unless liblsl dropped some)
        assert sel.sum() >= 0.99 * t.n_samples and sel.sum() <= t.n_samples, (t.key, sel.sum(), t.n_samples)
        got_t, got_v = s_ts[sel], s_vals[sel]
        idx = np.searchsorted(lsl_t, got_t).clip(0, len(lsl_t) - 1)
        idx = np.where(np.abs(lsl_t[idx - 1] - got_t) < np.abs(lsl_t[idx] - got_t), idx - 1, idx)
        assert np.max(np.abs(lsl_t[idx] - got_t)) < 2e-3  # the stream's and the file's time stamps agree
        np.testing.assert_allclose(got_v[:, 0:3], smp["position"][idx], atol=1e-6)
        np.testing.assert_allclose(got_v[:, 9:12], smp["force"][idx], atol=1e-5)
        np.testing.assert_array_equal(got_v[:, 15], smp["flags"][idx])

        # the EMG recorded into the trial, on the trial clock
        ext = t.load_external()[emg_name]
        assert ext.attrs["type"] == "EMG" and ext.attrs["channel_labels"].startswith("emg1,emg2")
        dur = lsl_t[-1] - lsl_t[0]
        assert abs(ext.n_samples - dur * EMG_RATE) <= 0.02 * dur * EMG_RATE
        assert ext.time[0] >= 0 and ext.time[-1] <= dur
        # each EMG sample carries its own send time: on the trial clock it must sit at that time (within 2 ms)
        sent = emg.t0 + ext.data[:, 0].astype(np.float64)
        assert np.max(np.abs(ext.time + lsl_t[0] - sent)) < 2e-3

    # markers: the documented order
    markers = [json.loads(m[0]) for m in listener.got["markers"][0]]
    m_ts = listener.got["markers"][1]
    events = [m["event"] for m in markers]
    per_trial = ["countdown", "trial_start", "trial_end", "questionnaire_start", "questionnaire_end",
                 "questionnaire_start", "questionnaire_end"]
    assert events == ["session_start"] + per_trial * 3 + ["session_end"], events
    starts = [(m, ts) for m, ts in zip(markers, m_ts) if m["event"] == "trial_start"]
    for (m, ts), t in zip(starts, data.trials):
        assert m["trial"] == t.trial_index and m["mode"] == t.mode and m["seed"] == t.seed
        t0 = t.load_samples(["timestamps"])["timestamps"][0] + t.attrs["lsl_clock_offset_s"]
        assert abs(ts - t0) < 1e-6  # stamped with the LSL time of step 0

    # the docs' pyxdf alignment example runs on an XDF file of what the lab recorded
    xdf = tmp_path / "session.xdf"
    streams = []
    for key, fmt in (("samples", "float32"), ("markers", "string"), ("emg", "float32")):
        vals, stamps = listener.got[key]
        # LabRecorder writes a clock offset every 5 s; one machine: offset 0
        offsets = [(t, 0.0) for t in np.arange(stamps[0], stamps[-1] + 5.0, 5.0)]
        streams.append({"xml": listener.infos[key].as_xml(), "format": fmt, "data": vals, "stamps": stamps,
                        "offsets": offsets})
    write_xdf(xdf, streams)
    code = re.search(r"```python\n(.*?)```", (ROOT / "docs" / "lsl.md").read_text(), re.S).group(1)
    ns: dict = {}
    exec(compile(code, "docs/lsl.md", "exec"), ns)
    for t in data.trials:
        out = ns["align"](xdf, path, t.key, emg_name)
        assert len(out["xdf_time"]) >= 0.99 * len(out["trial_time"])
        j = np.searchsorted(out["trial_time"], out["xdf_time"] - 1e-9).clip(0, len(out["trial_time"]) - 1)
        assert np.max(np.abs(out["trial_time"][j] - out["xdf_time"])) < 2e-3
        np.testing.assert_allclose(out["xdf_position"], out["position"][j], atol=1e-6)
        ext = t.load_external()[emg_name]
        assert abs(len(out["emg_time"]) - ext.n_samples) <= 2
        assert out["emg_time"].min() >= 0 and out["emg_time"].max() <= out["trial_time"][-1]


    # export --samples writes each recorded stream beside the trial's sample CSV
    sdir = tmp_path / "samples"
    proc = subprocess.run([sys.executable, "-m", "softnash_study", "export", str(tmp_path / "data"), "--out",
                           str(tmp_path / "trials.csv"), "--samples", str(sdir)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for t in data.trials:
        ext = t.load_external()[emg_name]
        lines = (sdir / f"L01_{t.trial_index:02d}_{t.mode}_{emg_name}.csv").read_text().splitlines()
        assert lines[0] == "time_s," + ",".join(f"emg{i}" for i in range(1, 9))
        assert len(lines) == 1 + ext.n_samples
        first = [float(x) for x in lines[1].split(",")]
        assert first[0] == pytest.approx(ext.time[0], abs=1e-8) and first[1] == pytest.approx(float(ext.data[0, 0]))


def test_a_required_stream_that_never_appears_refuses_cleanly(tmp_path):
    proto = lsl_protocol(tmp_path, "    - {name: never-there-amp}\n").read_text().replace("wait_s: 10", "wait_s: 0.5")
    (tmp_path / "lsl.yaml").write_text(proto)
    cmd = [sys.executable, "-m", "softnash_study", "run", str(tmp_path / "lsl.yaml"), "--pilot", "--participant", "L02",
           "--device", "sim", "--answers", str(ANSWERS), "--data", str(tmp_path / "data"), "--no-display"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("Error: lsl.record: no LSL stream found") and "never-there-amp" in last
    assert "--no-lsl-wait" in last and "Traceback" not in proc.stderr
    assert not (tmp_path / "data" / "L02.h5").exists()  # nothing was written
    # --no-lsl-wait goes on without it, and says so
    proc = subprocess.run(cmd + ["--no-lsl-wait"], cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    assert "Warning: LSL streams not found, not recorded: name='never-there-amp'" in proc.stderr
    assert "Warning: no LSL recorder is connected to softnash-markers" in proc.stderr  # checked once, not waited for
    assert "waiting up to" not in proc.stderr
    assert all(not t.external for t in storage.read_participant(tmp_path / "data" / "L02.h5").trials)
