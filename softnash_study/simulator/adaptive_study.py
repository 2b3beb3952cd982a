"""``softnash simulate`` on an adaptive protocol: tuned trials, the recommendation, the comparison, the files.

Participants run in parallel (trial k of all of them in one batch), trials in sequence:
each TUNE trial's tau is chosen from that participant's history before the batch of trial
k runs (:func:`~softnash_study.simulator.adaptive.tune_simulated`).  After the last tuning
trial the recommendation (posterior-mean optimum) is computed, and the comparison trials of
the schedule (the comparison mode and RECOMMENDED, counterbalanced) run as one batch.  The
files have the layout of a session's (:mod:`softnash_study.storage.tuning`): the choice and
the objective's metrics with every TUNE trial, ``/tuning`` with the recommendation, so
``export`` and ``analyze`` read them as they read real sessions.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np

from softnash_study.config.protocol import Mode
from softnash_study.config.tuning import RECOMMENDED_MODE, TUNE_MODE
from softnash_study.errors import InputError
from softnash_study.simulator.adaptive import tune_simulated
from softnash_study.tuning.record import recommendation_dict, tuning_attrs


def ratings_refusal(names: list[str]) -> InputError:
    """The one-line error for a rating objective without scripted answers."""
    return InputError(f"tuning.objective: the simulated participant gives no ratings ({', '.join(names)}); "
                      "script them with --answers, or use a metrics-only objective (rms_mm, conflict_J, nfi)")


def _ratings(answers, names: list[str]):
    if not names:
        return None
    if answers is None:
        raise ratings_refusal(names)
    return lambda pid, k: {n: float(answers.for_trial(k + 1)[n].score) for n in names}


def _comparison(p, rows, runs, dtype) -> dict[str, list]:
    """The comparison trials of every participant (after the tuning trials), as one batch:
    {id: [(record, summary)]}."""
    from softnash_study.simulator.batch import TrialSpec, simulate_batch
    from softnash_study.simulator.participant import participant_seed

    n_tune = p.tuning.tuning_trials
    taus = sorted({r.recommendation.tau for r in runs})
    variant = p.model_copy(update={"modes": list(p.modes) + [Mode(name=f"TAU_{i}", kind="softnash", tau=float(t))
                                                             for i, t in enumerate(taus)]})
    specs, owners = [], []
    for row, run in zip(rows, runs):
        for i, t in enumerate(row.trials[n_tune:], start=n_tune + 1):
            mode = f"TAU_{taus.index(run.recommendation.tau)}" if t.mode == RECOMMENDED_MODE else t.mode
            specs.append(TrialSpec(participant=row.id, participant_seed=participant_seed(p.study.seed, row.id),
                                   trial_index=i, mode=mode, trial_seed=int(t.seed)))
            owners.append((row.id, t.mode))
    out: dict[str, list] = {row.id: [] for row in rows}
    summaries: list[dict] = []
    records = simulate_batch(variant, specs, dtype=dtype, summaries=summaries)
    for (pid, mode), rec, summ in zip(owners, records, summaries):
        rec.mode = mode
        out[pid].append((rec, summ))
    return out


def simulate_adaptive(loaded, rows, *, data_dir: Path, meta: dict, answers, dtype: str,
                      compression: Optional[str]) -> tuple[list[dict], dict]:
    """Simulate and write every participant of ``rows`` (schedule rows of an adaptive protocol).

    Returns the per-trial summaries (participant, trial, mode, tau, metrics) and the timings.
    """
    from softnash_study import storage
    from softnash_study.simulator.study import _simulated_info

    p = loaded.protocol
    tuning = p.tuning
    t0 = time.perf_counter()
    seeds = {r.id: [int(t.seed) for t in r.trials] for r in rows}
    runs = tune_simulated(p, tuning, [r.id for r in rows], lambda pid, k: seeds[pid][k],
                          ratings=_ratings(answers, tuning.ratings), keep_records=True)
    comparison = _comparison(p, rows, runs, np.dtype(dtype))
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    out: list[dict] = []
    for row, run in zip(rows, runs):
        trials = []
        for k, (rec, choice, summ) in enumerate(zip(run.records, run.choices, run.rows), start=1):
            rec.mode = TUNE_MODE
            rec.attrs.update(tuning_attrs(k, choice, summ))
            trials.append((rec, summ))
        trials += comparison[row.id]
        for rec, summ in trials:
            rec.attrs["device_backend"] = "sim"
            out.append({"participant": row.id, "trial": rec.trial_index, "mode": rec.mode, "tau": rec.tau,
                        "complete": rec.complete, **{k: summ[k] for k in ("rms_mm", "conflict_J", "assist_Ns", "nfi")}})
        storage.write_participant(
            Path(data_dir) / f"{row.id}.h5", participant=row.id, loaded_protocol=loaded,
            schedule_trials=[(t.mode, int(t.seed)) for t in row.trials],
            schedule_meta=dict(meta, sequence=int(row.sequence)), simulated=True,
            device={"backend": "sim", "model": "simulated stylus + participant"},
            trials=[(rec, answers.for_trial(rec.trial_index) if answers is not None else {}) for rec, _ in trials],
            compression=compression, recommendation=recommendation_dict(run.recommendation, len(run.choices)),
            participant_info=_simulated_info(p, row.id))
    return out, {"trials": sum(len(r.trials) for r in rows), "simulate_s": t_sim, "write_s": time.perf_counter() - t0}
