"""A break: the rest screen, the experimenter's end-now and extend, the device's idle hook, the log."""

from __future__ import annotations

import io
import time


from softnash_study.servo.trial import StopFlag
from softnash_study.session.breaks import take_break
from softnash_study.session.ui import SessionUI


class Display:
    def __init__(self):
        self.rest, self.messages = [], []

    def show_rest(self, left, text):
        self.rest.append((left, text))

    def show_message(self, text):
        self.messages.append(text)


def brk(seconds, lines="", *, interactive=True, stop=None, display=None):
    log, err = [], io.StringIO()
    ui = SessionUI(inp=io.StringIO(lines), out=io.StringIO(), err=err, interactive=interactive)
    t0 = time.monotonic()
    res = take_break(seconds, after_trial=3, ui=ui, display=display, stop=stop or StopFlag(), message="Rest now.",
                     extend_s=30, log=lambda k, x: log.append((k, x)))
    return res, log, err.getvalue(), time.monotonic() - t0


def test_a_break_runs_its_length_and_shows_the_time_left():
    display = Display()
    res, log, err, wall = brk(0.6, interactive=False, display=display)
    assert res.ended_by == "time" and 0.6 <= res.length_s < 1.5 and wall >= 0.6
    assert log[0] == ("break_start", "planned 0.6 s") and log[1][0] == "break_end"
    assert log[1][1] == f"took {res.length_s:.1f} s of 0.6 s planned"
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


def test_a_break_leaves_the_device_to_its_idle_state(tmp_path, quick_yaml):
    """break_after_trial never calls the device: a command from the break would take the Omega.6
    from the idle service that keeps its zero-force commands flowing."""
    from types import SimpleNamespace

    from softnash_study import storage
    from softnash_study.config.protocol import load_protocol, parse_protocol
    from softnash_study.session.breaks import break_after_trial

    class Untouchable:
        def __getattr__(self, name):
            raise AssertionError(f"the break used the device ({name})")

    p = parse_protocol(quick_yaml.read_text() + "breaks:\n  after_each_trial_s: 0.3\n")
    path = tmp_path / "P01.h5"
    storage.create_participant_file(path, participant="P01", loaded_protocol=load_protocol(quick_yaml),
                                    schedule_trials=[("NONE", 1), ("CLASSIC", 2)], schedule_meta={}, simulated=True,
                                    device={"backend": "sim"})
    ui = SessionUI(inp=io.StringIO(), out=io.StringIO(), err=io.StringIO(), interactive=False)
    s = SimpleNamespace(p=p, path=path, device=Untouchable(), ui=ui, display=None, stop=StopFlag(), realtime=True,
                        interactive=False)
    taken = break_after_trial(s, done=1, total=2, after_trial=1)
    assert taken.ended_by == "time" and taken.length_s >= 0.3
    events = storage.read_participant(path).events
    assert [(e.kind, e.trial_index) for e in events] == [("break_start", 1), ("break_end", 1)]
    assert events[0].text == "planned 0.3 s" and events[1].text.endswith("of 0.3 s planned")
    assert break_after_trial(s, done=2, total=2, after_trial=2) is None  # none after the last
    s.realtime = False  # a scripted run as fast as possible takes no breaks
    assert break_after_trial(s, done=1, total=2, after_trial=1) is None
