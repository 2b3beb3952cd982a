"""Adaptive sessions: the protocol's ``tuning:`` block run trial by trial (docs/tuning.md).

The schedule row holds ``tuning_trials`` x TUNE, then the comparison block (the comparison
mode and RECOMMENDED).  Before a TUNE trial its tau is chosen from the participant's file:

    history   (tau_i, J_i) of the complete TUNE trials, in tuning_index order
              (:func:`softnash_study.tuning.history.history`, :func:`~softnash_study.tuning.objective.costs`)
    choice    tau_{n+1} = argmax_grid acquisition(GP posterior | history)   (tuning.optimiser.choose_next)

so the choice is a pure function of the seed and the stored history: a resumed session (after
a crash or SIGKILL) rebuilds it from the file, with no state of its own, and chooses exactly
what the uninterrupted session would have.  The choice (tau, acquisition, posterior mean and
SD at tau) is stored with the trial, with the metrics the objective takes from it
(:func:`softnash_study.tuning.record.tuning_attrs`).  When no TUNE trial is left, the
recommendation (the posterior-mean optimum and its 95 % range) is committed as ``/tuning``
once; the RECOMMENDED trials then run at its tau.

The trial's gains are those of an ad-hoc softnash mode at tau with the protocol's weights
(:func:`softnash_study.control.modes.mode_gains`, the same as a protocol NASH mode), named
TUNE or RECOMMENDED so that the trial's key and mode are the schedule's.

Repeats and undone skips (the experimenter's menu) must keep the history a history: only the
latest complete TUNE trial can be repeated, and only before the recommendation (the taus chosen
after a trial depend on it); a skipped TUNE trial can be brought back only before the
recommendation (the recommendation is never replaced).

Blinding: the participant never sees tau; a blind session shows the experimenter only the
tuning progress (``tuning trial 3 of 10``), never a tau.

On the Omega.6 the optimiser runs in a worker process (:class:`Optimiser`): a GP fit holds the
GIL in stretches of 10-30 ms (scikit-learn, scipy's L-BFGS), long enough to starve the idle
service's 1 kHz zero-force commands past the device's 20 ms watchdog; in its own process it
cannot, and the session only waits for the answer.  The same functions with the same inputs
give the same choices in either process.
"""

from __future__ import annotations

import math
import os
from typing import Any, Optional

from softnash_study.clock import now_iso
from softnash_study.config.protocol import Mode
from softnash_study.config.tuning import ADAPTIVE_MODES, RECOMMENDED_MODE, TUNE_MODE
from softnash_study.errors import InputError


def is_adaptive(s) -> bool:
    """The session's protocol has a tuning block."""
    return getattr(s.p, "tuning", None) is not None


def _stored(s):
    from softnash_study import storage

    return storage.read_participant(s.path) if s.path.exists() else None


def _history(s, data):
    from softnash_study.tuning import history, objective

    taus, rows = history.history(s.p.tuning, data.trials if data is not None else [])
    return taus, list(objective.costs(s.p.tuning, rows))


def adhoc_gains(s, name: str, tau: float):
    """The gains of a softnash mode ``name`` at ``tau`` with the protocol's weights (as a NASH mode's);
    from the grid's gains when :func:`check_hardware_range` computed them (on the Omega.6: no Riccati
    solve between trials, where it would hold the GIL for 10-20 ms)."""
    import dataclasses

    from softnash_study.control.modes import mode_gains, protocol_velocity_window_s

    known = (getattr(s, "grid_gains", None) or {}).get(float(tau))
    if known is not None:
        return dataclasses.replace(known, name=name)
    return mode_gains(s.gains.model, s.p.controller, Mode(name=name, kind="softnash", tau=float(tau)),
                      P_literal=s.gains.P, velocity_window_s=protocol_velocity_window_s(s.p))


class TunedTrial:
    """A TUNE trial's choice, kept until its record is committed."""

    def __init__(self, index: int, choice):
        self.index = index  #: 1-based tuning_index
        self.choice = choice  #: tuning.optimiser.Choice

    def attrs(self, record) -> dict[str, Any]:
        """The trial's tuning record; the metrics from its samples (NaN when it did not finish)."""
        from softnash_study.tuning.record import tuning_attrs

        row: dict[str, float] = {}
        if record.complete and record.n_samples:
            from softnash_study.analysis.metrics import trial_metrics

            m = trial_metrics(record.samples, dt=1.0 / record.sample_rate_hz)
            row = {"rms_mm": float(m.rms_mm), "conflict_J": float(m.conflict_J), "nfi": float(m.nfi)}
        return tuning_attrs(self.index, self.choice, row)


def _exit_with_parent() -> None:
    """In the worker: exit as soon as the session's process is gone (also after its SIGKILL)."""
    import multiprocessing
    import threading
    from multiprocessing.connection import wait

    parent = multiprocessing.parent_process()

    def watch() -> None:
        wait([parent.sentinel])
        os._exit(0)

    if parent is not None:
        threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


class Optimiser:
    """The optimiser's calls (:mod:`softnash_study.tuning.optimiser`), in this process, or with
    ``separate`` in one worker process started (and warmed up) before the device opens.  If the
    worker dies, the calls continue in this process (``say`` tells the experimenter): the same
    function of the same history, so the same choices."""

    def __init__(self, *, separate: bool, say=None):
        self._pool = None
        self._say = say or (lambda text: None)
        if not separate:
            warm_up()
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_exit_with_parent)
        self._call(warm_up)

    @property
    def separate(self) -> bool:
        return self._pool is not None

    def _call(self, fn, *args):
        from concurrent.futures.process import BrokenProcessPool

        if self._pool is not None:
            try:
                return self._pool.submit(fn, *args).result()
            except BrokenProcessPool:
                self._say("warning: the optimiser's worker process ended; choosing tau in the session's process "
                          "from now on (the same choices)")
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
        return fn(*args)

    def choose_next(self, *args):
        from softnash_study.tuning.optimiser import choose_next

        return self._call(choose_next, *args)

    def recommend(self, *args):
        from softnash_study.tuning.optimiser import recommend

        return self._call(recommend, *args)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _optimiser(s) -> Optimiser:
    if getattr(s, "optimiser", None) is None:  # not started with the device (a check, a test): in-process
        s.optimiser = Optimiser(separate=False)
    return s.optimiser


def trial_gains(s, nxt) -> tuple[Any, Optional[TunedTrial]]:
    """The mode gains of trial ``nxt``; for a TUNE trial also its choice (see the module docstring)."""
    if nxt.mode not in ADAPTIVE_MODES:
        return s.gains.mode(nxt.mode), None
    if nxt.mode == RECOMMENDED_MODE:
        ensure_recommendation(s)
        data = _stored(s)
        rec = None if data is None else data.tuning
        if rec is None:
            raise InputError(f"{s.path}: trial {nxt.index} runs the recommended tau, but no recommendation is "
                             "stored (every tuning trial must be complete or skipped first)")
        tau = float(rec["recommended_tau"])
        s.ui.experimenter(f"trial {nxt.index}: the recommended tau" + ("" if s.ui.blind else f" {tau:.3g}"))
        return adhoc_gains(s, RECOMMENDED_MODE, tau), None
    taus, costs = _history(s, _stored(s))
    choice = _optimiser(s).choose_next(s.p.tuning, s.pid, taus, costs)
    n = len(taus) + 1
    total = s.p.tuning.tuning_trials
    if s.ui.blind:
        s.ui.experimenter(f"tuning trial {n} of {total}: tau chosen from {len(taus)} trials (hidden)")
    else:
        how = "space-filling start" if choice.method == "initial" else \
            f"{choice.method} {choice.acquisition:.3g}, predicted J {choice.mean:.3g} +- {choice.sd:.3g}"
        s.ui.experimenter(f"tuning trial {n} of {total}: tau {choice.tau:.3g} ({how})")
    return adhoc_gains(s, TUNE_MODE, choice.tau), TunedTrial(n, choice)


def tune_due(state) -> bool:
    """A TUNE trial is still due (neither complete nor skipped)."""
    done = set(state.complete) | set(state.skipped)
    return any(t.mode == TUNE_MODE and t.index not in done for t in state.planned)


def ensure_recommendation(s) -> None:
    """Commit ``/tuning`` once no TUNE trial is due and its questionnaires are answered (a no-op if
    it is stored, or the protocol is not adaptive)."""
    from softnash_study import storage
    from softnash_study.tuning.record import recommendation_dict

    if not is_adaptive(s) or not s.path.exists():
        return
    state = s.state()
    if tune_due(state) or any(s.planned[i - 1][0] == TUNE_MODE for i in state.missing_questionnaires):
        return
    data = _stored(s)
    if data.tuning is not None:
        return
    taus, costs = _history(s, data)
    if len(taus) < 2:
        raise InputError(f"{s.path}: only {len(taus)} tuning trial(s) complete; a recommendation needs 2 "
                         "(undo a skip with u N)")
    rec = _optimiser(s).recommend(s.p.tuning, s.pid, taus, costs)
    text = f"tau {rec.tau:.6g} (95 % {rec.tau_low:.6g} to {rec.tau_high:.6g}) from {len(taus)} tuning trials"
    storage.commit_recommendation(s.path, recommendation_dict(rec, len(taus)),
                                  events=[storage.Event(now_iso(), "recommendation", None, text)])
    if s.streams is not None:
        s.streams.marker("recommendation", tuning_trials=len(taus))
    s.ui.experimenter("tuning done: " + (f"the recommendation from {len(taus)} trials is stored (hidden)"
                                         if s.ui.blind else f"recommended tau {rec.tau:.3g} (95 % {rec.tau_low:.3g} "
                                         f"to {rec.tau_high:.3g}) from {len(taus)} tuning trials"))


def menu_refusal(path, planned, n: int, action: str) -> Optional[str]:
    """Why the menu may not ``repeat`` / ``unskip`` trial ``n`` of an adaptive session (None: it may)."""
    from softnash_study import storage

    if not 1 <= n <= len(planned) or planned[n - 1][0] != TUNE_MODE or not path.exists():
        return None
    data = storage.read_participant(path)
    if data.tuning is not None:
        return (f"trial {n} is a tuning trial and the recommendation is stored (it is never replaced); "
                f"it cannot be {'repeated' if action == 'repeat' else 'brought back'}")
    if action == "repeat":
        tuned = [t for t in data.trials if t.mode == TUNE_MODE and t.complete]
        latest = max(tuned, key=lambda t: int(t.attrs.get("tuning_index", 0)), default=None)
        if latest is not None and latest.trial_index != n and data.trial(n) is not None and data.trial(n).complete:
            return (f"trial {n} is not the latest tuning trial (trial {latest.trial_index} is): the taus chosen "
                    "after it depend on it; only the latest tuning trial can be repeated")
    return None


def check_hardware_range(s) -> None:
    """On the Omega.6 every tau the optimiser may choose is held to the released-stylus check of the
    protocol's modes (:func:`~softnash_study.session.opening.refuse_active_modes`): the whole grid, up front
    (and its gains kept, ``s.grid_gains``: every choice and the recommendation is a grid point)."""
    from softnash_study.tuning.optimiser import tau_grid

    if not (is_adaptive(s) and s.hardware):
        return
    s.grid_gains = {float(t): adhoc_gains(s, TUNE_MODE, float(t)) for t in tau_grid(s.p.tuning)}
    active = [t for t, g in s.grid_gains.items() if g.release.grows]
    if not active:
        return
    taus = f"tau {active[0]:.4g}" + (f" to {active[-1]:.4g}" if len(active) > 1 else "")
    if not s.p.safety.allow_active_modes:
        raise InputError(f"tuning.parameter.range: {taus} puts energy into a released stylus with zero device "
                         "damping (see `softnash gains`); narrow the range, or set safety.allow_active_modes: true "
                         "after a release test; nothing was written")
    s.ui.experimenter(f"warning: {taus} of the tuning range would drive a released stylus with zero device "
                      "damping; allowed because the protocol sets safety.allow_active_modes: true")


def warm_up() -> None:
    """Import the optimiser's library and fit one GP before the device opens: the first import and fit
    take long enough to starve the idle service (the watchdog) if they came between two trials."""
    from softnash_study.config.tuning import Tuning
    from softnash_study.tuning.optimiser import choose_next

    t = Tuning.model_validate({"parameter": {"range": [0.0, 1.0], "grid_points": 11}, "tuning_trials": 3,
                               "objective": {"rms_mm": {"weight": 1, "scale": 1}},
                               "acquisition": {"initial_trials": 1, "restarts": 0}})
    choose_next(t, "warm-up", [0.0, 1.0], [1.0, math.e])
