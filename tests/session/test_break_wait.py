"""A break: the rest screen, the experimenter's end-now and extend, the device's idle hook, the log."""

from __future__ import annotations

import contextlib
import io
import time

import numpy as np

from softnash_study.servo.trial import StopFlag
from softnash_study.session.breaks import take_break
from softnash_study.session.ui import SessionUI


class Device:
    def __init__(self):
        self.forces, self.idle_depth, self.idle_entered = [], 0, 0

    def send_force(self, f):
        self.forces.append((np.array(f, dtype=float), self.idle_depth))

    @contextlib.contextmanager
    def idle(self):
        self.idle_entered += 1
        self.idle_depth += 1
        try:
            yield
        finally:
            self.idle_depth -= 1


class Display:
    def __init__(self):
        self.rest, self.messages = [], []

    def show_rest(self, left, text):
        self.rest.append((left, text))

    def show_message(self, text):
        self.messages.append(text)


def brk(seconds, lines="", *, interactive=True, stop=None, device=None, display=None):
    log, err = [], io.StringIO()
    ui = SessionUI(inp=io.StringIO(lines), out=io.StringIO(), err=err, interactive=interactive)
    t0 = time.monotonic()
    res = take_break(seconds, after_trial=3, ui=ui, display=display, device=device or Device(),
                     stop=stop or StopFlag(), message="Rest now.", extend_s=30, log=lambda k, x: log.append((k, x)))
    return res, log, err.getvalue(), time.monotonic() - t0


def test_a_break_runs_its_length_on_an_idle_device_and_shows_the_time_left():
    device, display = Device(), Display()
    res, log, err, wall = brk(0.6, interactive=False, device=device, display=display)
    assert res.ended_by == "time" and 0.6 <= res.length_s < 1.5 and wall >= 0.6
    assert log[0] == ("break_start", "planned 0.6 s") and log[1][0] == "break_end"
    assert log[1][1] == f"took {res.length_s:.1f} s of 0.6 s planned"
    # zero force, sent inside the device's idle state, which is left again at the end
    assert device.idle_entered == 1 and device.idle_depth == 0
    assert len(device.forces) == 1 and np.all(device.forces[0][0] == 0) and device.forces[0][1] == 1
    lefts = [left for left, _ in display.rest]
    assert lefts and all(0 < x <= 0.6 for x in lefts) and lefts == sorted(lefts, reverse=True)
    assert {text for _, text in display.rest} == {"Rest now."} and display.messages == ["The break is over."]
    assert "break of 0.6 s after trial 3" in err


def test_the_experimenter_extends_and_ends_a_break():
    res, log, err, wall = brk(60, "+5\n+x\n\n")
    assert res.ended_by == "experimenter" and res.extended_s == 5 and wall < 5
    assert "break extended by 5 s" in err and "'+x': + extends by 30 s" in err
    assert log[1] == ("break_end", f"took {res.length_s:.1f} s of 60 s planned, extended by 5 s, ended by the experimenter")


def test_an_extension_makes_the_break_longer():
    res, _, _, wall = brk(0.3, "+0.5\n")  # then end of input: the break runs out by itself
    assert res.ended_by == "time" and res.extended_s == 0.5 and 0.8 <= res.length_s and wall >= 0.8


def test_ctrl_c_ends_a_break_and_says_so():
    stop = StopFlag()
    stop.set("interrupted by the experimenter (Ctrl-C)")
    res, log, _, wall = brk(30, interactive=False, stop=stop)
    assert res.ended_by == "interrupted" and wall < 1
    assert log[1][1].endswith("interrupted (Ctrl-C)")


def test_a_device_without_an_idle_state_gets_zero_force():
    class Plain:
        forces = []

        def send_force(self, f):
            self.forces.append(np.array(f))

    dev = Plain()
    res, *_ = brk(0.05, interactive=False, device=dev)
    assert res.ended_by == "time" and len(dev.forces) == 1 and not dev.forces[0].any()
