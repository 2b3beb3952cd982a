"""Adaptive (tuned-tau) trials on simulated participants: participants in parallel, trials sequential.

A tuned trial runs an ad-hoc Soft-Nash mode at the chosen tau; its gains come from
:mod:`softnash_study.control.modes` exactly as for a protocol mode (the protocol's modes
are replaced by one softnash mode per distinct tau; nothing is compiled per tau: the
compiled servo step takes the gains as arrays).  Trial k of every participant is
simulated in one batch, then each participant's optimiser chooses the tau of trial k+1
from that participant's own history (:func:`softnash_study.tuning.optimiser.choose_next`).
The objective here can use the per-trial metrics only (rms_mm, conflict_J, nfi): the
simulated participant answers no questionnaires.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

from softnash_study.config.protocol import Mode, Protocol
from softnash_study.config.tuning import OBJECTIVE_METRICS, Tuning
from softnash_study.errors import InputError
from softnash_study.simulator.batch import TrialSpec, simulate_batch
from softnash_study.simulator.participant import participant_seed
from softnash_study.tuning import objective, optimiser


@dataclass(frozen=True)
class TauJob:
    """One simulated trial at an ad-hoc tau."""

    participant: str
    tau: float
    trial_seed: int
    trial_index: int = 1


@dataclass
class TunedParticipant:
    """One participant's tuning run: the choice and metrics of every trial, and the recommendation."""

    participant: str
    choices: list = field(default_factory=list)  #: optimiser.Choice per trial
    rows: list = field(default_factory=list)  #: {rms_mm, conflict_J, nfi, assist_Ns} (and ratings) per trial
    records: list = field(default_factory=list)  #: the TrialRecord of every trial (with ``keep_records``)
    recommendation: Optional[optimiser.Recommendation] = None

    @property
    def taus(self) -> list[float]:
        return [c.tau for c in self.choices]


def tau_protocol(protocol: Protocol, taus: Sequence[float]) -> Protocol:
    """``protocol`` with its modes replaced by one softnash mode ``TAU_<i>`` per tau (same weights)."""
    modes = [Mode(name=f"TAU_{i}", kind="softnash", tau=float(t)) for i, t in enumerate(taus)]
    return protocol.model_copy(update={"modes": modes})


def simulate_taus(protocol: Protocol, jobs: Sequence[TauJob], *, records: Optional[list] = None,
                  dtype=np.float32) -> list[dict]:
    """The per-trial metrics of every job, simulated as one batch (the loop's own sums, docs/metrics.md).

    ``records``, if given, receives the jobs' TrialRecords (mode ``TAU_<i>``, tau the job's).
    """
    if not jobs:
        return []
    taus = sorted({float(j.tau) for j in jobs})
    variant = tau_protocol(protocol, taus)
    specs = [TrialSpec(participant=j.participant, participant_seed=participant_seed(protocol.study.seed, j.participant),
                       trial_index=j.trial_index, mode=f"TAU_{taus.index(float(j.tau))}", trial_seed=int(j.trial_seed))
             for j in jobs]
    rows: list[dict] = []
    out = simulate_batch(variant, specs, summaries=rows, dtype=dtype)
    if records is not None:
        records.extend(out)
    return rows


def check_metrics_only(tuning: Tuning) -> None:
    """The simulator answers no questionnaires: refuse an objective that needs ratings."""
    if tuning.ratings:
        raise InputError(f"tuning.objective: the simulated participant gives no ratings ({', '.join(tuning.ratings)}); "
                         f"simulate with a metrics-only objective ({', '.join(OBJECTIVE_METRICS)})")


def tune_simulated(protocol: Protocol, tuning: Tuning, participants: Sequence[str], trial_seed: Callable[[str, int], int],
                   *, choose: Optional[Callable] = None, ratings: Optional[Callable[[str, int], dict]] = None,
                   keep_records: bool = False) -> list[TunedParticipant]:
    """Run ``tuning.tuning_trials`` trials per participant, each tau chosen from that participant's history.

    ``choose(tuning, participant, taus, costs) -> Choice`` defaults to the Bayesian optimiser;
    ``trial_seed(participant, k)`` gives the target seed of tuning trial k (0-based);
    ``ratings(participant, k)`` the questionnaire scores of that trial ({name: score}; scripted
    answers), without which the objective may use the metrics only.  ``keep_records`` keeps
    every trial's TrialRecord in ``TunedParticipant.records``.
    """
    if ratings is None:
        check_metrics_only(tuning)
    choose = choose or optimiser.choose_next
    runs = [TunedParticipant(p) for p in participants]
    for k in range(tuning.tuning_trials):
        for run in runs:
            run.choices.append(choose(tuning, run.participant, run.taus, list(objective.costs(tuning, run.rows))))
        jobs = [TauJob(r.participant, r.choices[-1].tau, trial_seed(r.participant, k), k + 1) for r in runs]
        recs: list = []
        for i, (run, row) in enumerate(zip(runs, simulate_taus(protocol, jobs, records=recs if keep_records else None))):
            run.rows.append({**row, **(ratings(run.participant, k) if ratings is not None else {})})
            if keep_records:
                run.records.append(recs[i])
    for run in runs:
        run.recommendation = optimiser.recommend(tuning, run.participant, run.taus, list(objective.costs(tuning, run.rows)))
    return runs


def random_choice(seed: int) -> Callable:
    """A chooser for random search: tau drawn uniformly from the grid (log-uniform with log_scale)."""

    def choose(tuning: Tuning, participant: str, taus, costs) -> optimiser.Choice:
        rng = np.random.default_rng([seed, optimiser.participant_seed(tuning, participant), len(taus)])
        grid = optimiser.tau_grid(tuning)
        nan = float("nan")
        return optimiser.Choice(float(grid[rng.integers(len(grid))]), nan, nan, nan, "random")

    return choose
