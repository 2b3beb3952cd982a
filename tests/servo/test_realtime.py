"""Real-time pacing (servo/pacer.py): the Pacer on a fake clock, timing_summary, realtime_section.

The Pacer is driven by a fake clock whose ``sleep`` advances the clock instead of
sleeping, so the schedule it produces is exact and the tests take no real time.
"""

from __future__ import annotations

import gc
import os
import types

import numpy as np
import pytest

from softnash_study.servo import pacer as realtime
from softnash_study.servo.pacer import Pacer, TimingSummary, realtime_section, timing_summary

T = 0.001  # 1 kHz


class FakeClock:
    """A clock that only moves when something sleeps, spins or does work.

    Every ``clock()`` call costs ``tick`` seconds (a busy-wait makes progress);
    ``sleep(s)`` advances by ``s`` plus the OS's ``oversleep``.
    """

    def __init__(self, *, tick: float = 1e-6, oversleep: float = 0.0):
        self.now = 100.0
        self.tick = tick
        self.oversleep = oversleep
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        self.now += self.tick
        return self.now

    def sleep(self, s: float) -> None:
        assert s >= 0
        self.sleeps.append(s)
        self.now += s + self.oversleep

    def work(self, s: float) -> None:
        self.now += s


@pytest.fixture
def clock(monkeypatch) -> FakeClock:
    c = FakeClock()
    # realtime.Pacer calls time.sleep through the module's `time`; give it the fake's sleep
    monkeypatch.setattr(realtime, "time", types.SimpleNamespace(sleep=c.sleep, perf_counter=c))
    return c


def run_loop(pacer: Pacer, clock: FakeClock, n: int, *, work_s: float = 2e-4, stalls: dict[int, float] = {}):
    """Run ``n`` paced steps; step k's body takes ``work_s`` plus ``stalls.get(k, 0)``.

    Returns (wake times, lateness returned by wait())."""
    wakes, lates = np.zeros(n), np.zeros(n)
    pacer.start()
    for k in range(n):
        lates[k] = pacer.wait()
        wakes[k] = clock.now
        clock.work(work_s + stalls.get(k, 0.0))
    return wakes, lates


def test_on_time_steps_follow_the_deadlines(clock):
    pacer = Pacer(T, clock=clock)
    wakes, lates = run_loop(pacer, clock, 200)
    t0 = pacer.t0
    deadlines = t0 + np.arange(200) * T
    # each step wakes at its deadline, within the busy-wait resolution (one clock tick)
    assert np.all(wakes >= deadlines - 1e-12)
    assert np.all(wakes - deadlines <= 2 * clock.tick)
    assert np.all(lates <= 2 * clock.tick)
    assert pacer.reanchors == 0
    # hybrid wait: it sleeps until spin_s before the deadline, then spins (no sleep past the deadline)
    assert clock.sleeps and all(s <= T - pacer.spin + 1e-12 for s in clock.sleeps)


def test_stall_reanchors_instead_of_bursting(clock):
    """A 30 ms stall in step 99: step 100 is late by ~30 ms and reported; the schedule
    re-anchors at its wake-up, so steps 101, 102, ... wake one period apart from there
    instead of running back to back through the 30 missed deadlines."""
    stall = 0.030
    pacer = Pacer(T, clock=clock)
    wakes, lates = run_loop(pacer, clock, 200, stalls={99: stall})
    k = 100
    assert lates[k] == pytest.approx(stall + 2e-4 - T, abs=1e-5)  # body 0.2 ms + stall - one period
    assert pacer.reanchors == 1
    after = np.diff(wakes[k:])
    # one period apart from the stall's end: no burst (a burst would give ~30 steps 0.2 ms apart)
    assert np.all(np.abs(after - T) <= 3 * clock.tick), after.min()
    assert np.all(wakes[k + 1:] - (wakes[k] + np.arange(1, 200 - k) * T) <= 3 * clock.tick)
    # only the stalled step is late; the others are on time
    late = lates > 0.005
    assert late.tolist() == [i == k for i in range(200)]
    assert np.all(np.delete(lates, k) <= 2 * clock.tick)


def test_small_lateness_is_caught_up_without_reanchor(clock):
    """Below reanchor_s (2 ms) the schedule keeps its anchor: the steps after a 1.5 ms
    hiccup return to the original deadlines t0 + k T."""
    pacer = Pacer(T, clock=clock)
    wakes, lates = run_loop(pacer, clock, 50, stalls={19: 0.0015})
    assert pacer.reanchors == 0
    deadlines = pacer.t0 + np.arange(50) * T
    assert lates[20] == pytest.approx(0.0007, abs=1e-5)
    assert np.all(np.abs(wakes[22:] - deadlines[22:]) <= 2 * clock.tick)


def test_several_stalls_each_reanchor_and_are_reported(clock):
    pacer = Pacer(T, clock=clock)
    stalls = {30: 0.010, 80: 0.050, 81: 0.004}
    wakes, lates = run_loop(pacer, clock, 150, stalls=stalls)
    assert pacer.reanchors == 3
    reported = np.flatnonzero(lates > pacer.reanchor)
    assert reported.tolist() == [31, 81, 82]
    # after the last re-anchor, every step is one period after the previous one
    assert np.all(np.abs(np.diff(wakes[82:]) - T) <= 3 * clock.tick)


def test_oversleeping_os_is_absorbed_by_the_spin(monkeypatch):
    """An OS that wakes 0.3 ms late (less than spin_s) still meets every deadline."""
    c = FakeClock(oversleep=0.0003)
    monkeypatch.setattr(realtime, "time", types.SimpleNamespace(sleep=c.sleep, perf_counter=c))
    pacer = Pacer(T, spin_s=0.0004, clock=c)
    wakes, lates = run_loop(pacer, c, 100)
    assert np.all(lates <= 2 * c.tick)
    assert pacer.reanchors == 0


# --------------------------------------------------------------------------- timing_summary


def test_timing_summary_against_hand_computation():
    # read times (s): periods 1, 1, 1, 5, 1 ms
    ts = np.array([0.000, 0.001, 0.002, 0.003, 0.008, 0.009]) + 50.0
    late = np.array([False, False, False, False, True, False])
    s = timing_summary(ts, late)
    assert isinstance(s, TimingSummary)
    # sorted periods [1, 1, 1, 1, 5] ms: median 1 ms; p99 by linear interpolation at
    # rank 0.99 * 4 = 3.96 between 1 ms and 5 ms: 1 + 0.96 * 4 = 4.84 ms
    assert s.period_p50_us == pytest.approx(1000.0, abs=1e-3)
    assert s.period_p99_us == pytest.approx(4840.0, abs=1e-3)
    assert s.period_max_us == pytest.approx(5000.0, abs=1e-3)
    assert s.late_count == 1
    assert s.over_2ms_share == pytest.approx(1 / 5)
    assert s.n_periods == 5
    attrs = s.as_attrs()
    assert set(attrs) == {f"timing_{k}" for k in TimingSummary._fields}
    assert attrs["timing_late_count"] == 1 and isinstance(attrs["timing_late_count"], int)
    line = s.line()
    assert "p50 1000 us" in line and "p99 4840 us" in line and "max 5000 us" in line and "late 1" in line
    assert "20.00%" in line


def test_timing_summary_of_a_random_trial_matches_numpy():
    rng = np.random.default_rng(3)
    periods = rng.gamma(50, 1 / 50, 999) * 1e-3  # ~1 ms
    periods[[10, 500]] = [0.030, 0.0025]  # two stalls
    ts = np.concatenate([[0.0], np.cumsum(periods)])
    late = np.zeros(1000, bool)
    late[[11, 501]] = True
    s = timing_summary(ts, late)
    d = np.sort(periods * 1e6)
    # nearest-rank bounds around numpy's interpolated percentiles
    assert d[int(np.floor(0.99 * 998))] <= s.period_p99_us <= d[int(np.ceil(0.99 * 998))]
    assert d[499] == pytest.approx(s.period_p50_us)
    assert s.period_max_us == pytest.approx(30000.0)
    assert s.over_2ms_share == pytest.approx(2 / 999)
    assert s.late_count == 2 and s.n_periods == 999


@pytest.mark.parametrize("n", [0, 1])
def test_timing_summary_of_too_short_trials(n):
    s = timing_summary(np.zeros(n), np.ones(n, bool))
    assert np.isnan(s.period_p50_us) and np.isnan(s.period_max_us)
    assert s.n_periods == 0 and s.late_count == n and s.over_2ms_share == 0.0


# --------------------------------------------------------------------------- realtime_section


def test_realtime_section_freezes_gc_and_restores_everything():
    assert gc.isenabled()
    aff = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    with realtime_section(enabled=True) as applied:
        assert not gc.isenabled()
        assert applied["gc_frozen"] is True
        if aff is not None and applied["cpu_affinity"] is not None:
            assert os.sched_getaffinity(0) == {applied["cpu_affinity"]}
        if applied["sched_fifo"]:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0
    if aff is not None:
        assert os.sched_getaffinity(0) == aff
    if policy is not None:
        assert os.sched_getscheduler(0) == policy


def test_realtime_section_restores_after_an_exception():
    with pytest.raises(RuntimeError):
        with realtime_section(enabled=True):
            raise RuntimeError("boom")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_realtime_section_without_permission_is_silent(monkeypatch):
    def refuse(*a, **k):
        raise PermissionError("not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    with realtime_section(enabled=True) as applied:
        assert applied == {"gc_frozen": True, "sched_fifo": False, "cpu_affinity": None}
    assert gc.isenabled()


def test_realtime_section_disabled_changes_nothing():
    with realtime_section(enabled=False) as applied:
        assert gc.isenabled()
        assert applied == {"gc_frozen": False, "sched_fifo": False, "cpu_affinity": None}
