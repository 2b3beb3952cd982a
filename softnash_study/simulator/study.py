"""Simulated studies (``softnash simulate``): every scheduled trial of N simulated participants.

The schedule is generated (or taken from ``--schedule``), N participants are drawn
from the protocol's population (seeded from the study seed and their IDs), and
every trial runs through the same servo step, safety layer and simulated
stylus/participant as ``softnash run --device sim``; the files are the same
per-participant HDF5 files, marked simulated, so ``export`` and ``analyze`` work
unchanged.  Questionnaires are not invented: absent unless ``--answers`` scripts them.

Speed: trials of whole participants are grouped into batches of at most
``batch_trials`` trials and run as one array computation each
(:func:`~softnash_study.simulator.batch.simulate_batch`); ``workers`` processes run
batches in parallel.  Samples are recorded as float32 and, by default, files are
written without compression (fletcher32 checksums as always): LZF makes them 35 %
smaller but takes 2.5x as long to write, gzip 3x smaller-ish and 6x as long
(``compression``).
"""

from __future__ import annotations

import importlib
import math
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from softnash_study.config.protocol import LoadedProtocol
from softnash_study.errors import InputError


@dataclass
class SimStudyResult:
    files: list[Path]
    trials: list[dict]  # participant, trial, mode, tau, rms_mm, conflict_J, assist_Ns, nfi
    steps: int
    wall_s: float
    schedule_meta: dict = field(default_factory=dict)
    batches: list[dict] = field(default_factory=list)  # per batch: trials, simulate_s, write_s


def _plan(loaded: LoadedProtocol, participants: int, seed: Optional[int], schedule_path: Optional[Path]):
    from softnash_study.config import schedule as sch

    if schedule_path is not None:
        s = sch.load_schedule(schedule_path)
        sch.check_schedule_matches(s, loaded)
        if len(s.participants) < participants:
            raise InputError(f"--participants: {participants} asked but {schedule_path} has only {len(s.participants)}")
        source = str(schedule_path)
    else:
        s = sch.make_schedule(loaded, participants=participants, seed=seed)
        source = ""
    return s, s.participants[:participants], source


def _group(rows, n_modes: int, batch_trials: int) -> list[list]:
    per = max(1, batch_trials // max(1, n_modes))
    return [rows[i:i + per] for i in range(0, len(rows), per)]


class _LocalCounter:
    """The interface of ``multiprocessing.Value`` for the in-process path."""

    value = 0

    @staticmethod
    def get_lock():
        import contextlib

        return contextlib.nullcontext()


_COUNTER = None  # the worker processes' progress counter (inherited through the pool initializer)


def _init_worker(counter) -> None:
    global _COUNTER
    _COUNTER = counter


def _run_group(args) -> tuple[list[dict], dict]:
    """Worker: simulate a group of participants and write their files.

    The group runs as two sub-batches: while the second is simulated (in compiled code that
    releases the GIL), a thread writes the first one's files, so disk and CPU overlap.
    """
    (loaded, rows, data_dir, meta, answers_path, counter, dtype_name, compression) = args
    counter = counter if counter is not None else _COUNTER
    from concurrent.futures import ThreadPoolExecutor

    from softnash_study.simulator.batch import TrialSpec, simulate_batch
    from softnash_study.simulator.participant import participant_seed

    p = loaded.protocol
    answers = None
    if answers_path is not None:
        from softnash_study.questionnaires import ScriptedAnswers, load_questionnaires

        qs = load_questionnaires(p.questionnaires, base_dir=Path(loaded.path).resolve().parent if loaded.path else Path("."))
        answers = ScriptedAnswers.load(answers_path, qs)

    def progress(steps: int) -> None:
        if counter is not None:
            with counter.get_lock():
                counter.value += steps

    half = max(1, (len(rows) + 1) // 2)
    subs = [rows[i:i + half] for i in range(0, len(rows), half)]
    out: list[dict] = []
    t_sim = t_write = 0.0
    with ThreadPoolExecutor(max_workers=1) as writer:
        pending = []
        for sub in subs:
            specs = [TrialSpec(participant=r.id, participant_seed=participant_seed(p.study.seed, r.id), trial_index=i + 1,
                               mode=t.mode, trial_seed=int(t.seed)) for r in sub for i, t in enumerate(r.trials)]
            summaries: list[dict] = []
            t0 = time.perf_counter()
            records = simulate_batch(p, specs, dtype=np.dtype(dtype_name), progress=progress, summaries=summaries)
            t_sim += time.perf_counter() - t0
            for spec, rec, summ in zip(specs, records, summaries):
                rec.attrs["device_backend"] = "sim"
                out.append({"participant": spec.participant, "trial": rec.trial_index, "mode": rec.mode,
                            "tau": rec.tau, "complete": rec.complete, **summ})
            t0 = time.perf_counter()
            practice = _simulate_practice(p, sub, dtype=np.dtype(dtype_name), progress=progress)
            t_sim += time.perf_counter() - t0
            pending.append(writer.submit(_write_sub, loaded, sub, specs, records, data_dir, meta, answers, compression,
                                         practice))
        for f in pending:
            t_write += f.result()
    return out, {"trials": sum(len(r.trials) for r in rows), "simulate_s": t_sim, "write_s": t_write}


def _simulate_practice(p, rows, *, dtype, progress) -> dict[str, tuple[list, list]]:
    """Each participant's familiarization: ``{id: (plan [(mode, seed, duration_s)], records)}``.

    The practice trials run through the same batch simulation as the trials (one batch per
    practice duration), with the participant's own seeds (``config.procedure.practice_seed``).
    """
    from softnash_study.config.procedure import practice_plan, practice_protocol
    from softnash_study.simulator.batch import TrialSpec, simulate_batch
    from softnash_study.simulator.participant import participant_seed

    fam = p.familiarization
    if fam is None:
        return {}
    plans = {r.id: practice_plan(fam, study_seed=p.study.seed, participant=r.id, first_mode=r.trials[0].mode)
             for r in rows}
    records: dict[tuple[str, int], object] = {}
    for duration in sorted({s.duration_s for plan in plans.values() for s in plan}):
        specs = [TrialSpec(participant=pid, participant_seed=participant_seed(p.study.seed, pid), trial_index=s.index,
                           mode=s.mode, trial_seed=s.seed)
                 for pid, plan in plans.items() for s in plan if s.duration_s == duration]
        for spec, rec in zip(specs, simulate_batch(practice_protocol(p, duration), specs, dtype=dtype,
                                                   progress=progress)):
            rec.attrs["device_backend"] = "sim"
            records[(spec.participant, spec.trial_index)] = rec
    return {pid: ([(s.mode, s.seed, s.duration_s) for s in plan], [records[(pid, s.index)] for s in plan])
            for pid, plan in plans.items()}


def _simulated_info(p, pid: str):
    """A simulated participant's answers to the information form (marked simulated), or None."""
    from softnash_study.clock import now_iso
    from softnash_study.questionnaires.info import simulated_info
    from softnash_study.simulator.participant import participant_seed
    from softnash_study.storage import ParticipantInfo

    form = p.participant_info
    if form is None:
        return None
    values = simulated_info(form, seed=participant_seed(p.study.seed, pid), participant=pid)
    return ParticipantInfo(values=values, fields=[f.name for f in form.fields],
                           identifying=[f.name for f in form.fields if f.identifying], source="simulated",
                           recorded=now_iso(), simulated=True)


def _write_sub(loaded, rows, specs, records, data_dir, meta, answers, compression, practice) -> float:
    """Write the participant files of one sub-batch; returns the time it took."""
    from softnash_study import storage

    t0 = time.perf_counter()
    by_pid: dict[str, list] = {}
    for spec, rec in zip(specs, records):
        q = answers.for_trial(rec.trial_index) if answers is not None else {}
        by_pid.setdefault(spec.participant, []).append((rec, q))
    for r in rows:
        storage.write_participant(Path(data_dir) / f"{r.id}.h5", participant=r.id, loaded_protocol=loaded,
                                  schedule_trials=[(t.mode, int(t.seed)) for t in r.trials],
                                  schedule_meta=dict(meta, sequence=int(r.sequence)), simulated=True,
                                  device={"backend": "sim", "model": "simulated stylus + participant"},
                                  trials=by_pid[r.id], compression=compression,
                                  practice_plan=practice.get(r.id, ([], []))[0],
                                  practice=practice.get(r.id, ([], []))[1],
                                  participant_info=_simulated_info(loaded.protocol, r.id))
    return time.perf_counter() - t0


def simulate_study(loaded: LoadedProtocol, *, participants: int, data_dir: Path, seed: Optional[int] = None,
                   schedule_path: Optional[Path] = None, answers_path: Optional[Path] = None, workers: int = 0,
                   batch_trials: int = 48, dtype: str = "float32", compression: Optional[str] = None,
                   on_progress: Optional[Callable[[int, int], None]] = None) -> SimStudyResult:
    """Simulate a whole study into ``data_dir`` (one HDF5 file per participant).

    ``workers=0`` chooses ``min(cpu count, number of batches)``.  Existing files are
    never overwritten: the call refuses up front if any target file exists.
    """
    if participants < 1:
        raise InputError(f"--participants: must be >= 1, got {participants}")
    if workers < 0:
        raise InputError(f"--workers: must be >= 0, got {workers}")
    if compression not in (None, "lzf", "gzip"):
        raise InputError(f"--compression: must be none, lzf or gzip, got {compression!r}")
    if batch_trials < 1:
        raise InputError(f"batch_trials: must be >= 1, got {batch_trials}")
    tuning = loaded.protocol.tuning
    if tuning is not None and tuning.ratings and answers_path is None:
        from softnash_study.simulator.adaptive_study import ratings_refusal

        raise ratings_refusal(tuning.ratings)
    s, rows, source = _plan(loaded, participants, seed, schedule_path)
    data_dir = Path(data_dir)
    existing = [str(data_dir / f"{r.id}.h5") for r in rows if (data_dir / f"{r.id}.h5").exists()]
    if existing:
        raise InputError(f"--data: {len(existing)} participant file(s) exist already ({existing[0]}"
                         f"{', ...' if len(existing) > 1 else ''}); nothing was overwritten, choose a new folder")
    if answers_path is not None:  # validate before any work
        from softnash_study.questionnaires import ScriptedAnswers, load_questionnaires

        qs = load_questionnaires(loaded.protocol.questionnaires,
                                 base_dir=Path(loaded.path).resolve().parent if loaded.path else Path("."))
        ScriptedAnswers.load(answers_path, qs)
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--data: cannot create the folder {data_dir} ({exc.strerror or exc})") from None
    meta = {"design": s.design, "schedule_seed": int(s.seed), "schedule_file": source, "pilot": False}
    if loaded.protocol.tuning is not None:
        return _simulate_adaptive(loaded, rows, data_dir=data_dir, meta=meta, answers_path=answers_path, dtype=dtype,
                                  compression=compression, on_progress=on_progress)
    n_modes = len(loaded.protocol.modes)
    groups = _group(rows, n_modes, batch_trials)
    from softnash_study.config.procedure import practice_samples

    p = loaded.protocol
    total = sum(len(r.trials) for r in rows) * p.trial.n_samples + \
        len(rows) * practice_samples(p.familiarization, p.trial.sample_rate_hz)
    if workers == 0:
        workers = min(os.cpu_count() or 1, len(groups))
    workers = max(1, min(workers, len(groups)))
    importlib.import_module("softnash_study.simulator.batch")  # numba and the kernels load once, before the workers fork

    t0 = time.perf_counter()
    results: list[dict] = []
    timings: list[dict] = []
    if workers == 1:
        counter = _LocalCounter()
        for g in groups:
            part, timing = _run_group((loaded, g, data_dir, meta, answers_path, counter, dtype, compression))
            results += part
            timings.append(timing)
            if on_progress:
                on_progress(counter.value, total)
    else:
        ctx = mp.get_context("fork")
        counter = ctx.Value("q", 0)
        with ctx.Pool(workers, initializer=_init_worker, initargs=(counter,)) as pool:
            pending = pool.map_async(_run_group, [(loaded, g, data_dir, meta, answers_path, None, dtype, compression)
                                                  for g in groups],
                                     chunksize=1)
            while not pending.ready():
                pending.wait(0.1)
                if on_progress:
                    on_progress(counter.value, total)
            for part, timing in pending.get():
                results += part
                timings.append(timing)
        if on_progress:
            on_progress(counter.value, total)
    wall = time.perf_counter() - t0
    results.sort(key=lambda d: (d["participant"], d["trial"]))
    return SimStudyResult(files=[data_dir / f"{r.id}.h5" for r in rows], trials=results, steps=total, wall_s=wall,
                          schedule_meta=meta, batches=timings)


def _simulate_adaptive(loaded, rows, *, data_dir, meta, answers_path, dtype, compression, on_progress) -> SimStudyResult:
    """An adaptive protocol (simulator/adaptive_study.py): trials in sequence, participants in one batch per trial."""
    from softnash_study.simulator.adaptive_study import simulate_adaptive

    answers = None
    if answers_path is not None:
        from softnash_study.questionnaires import ScriptedAnswers, load_questionnaires

        qs = load_questionnaires(loaded.protocol.questionnaires,
                                 base_dir=Path(loaded.path).resolve().parent if loaded.path else Path("."))
        answers = ScriptedAnswers.load(answers_path, qs)
    if loaded.protocol.familiarization is not None:
        raise InputError("familiarization: the practice trials of an adaptive protocol are not simulated; "
                         "remove the familiarization block to simulate it")
    total = sum(len(r.trials) for r in rows) * loaded.protocol.trial.n_samples
    t0 = time.perf_counter()
    trials, timing = simulate_adaptive(loaded, rows, data_dir=data_dir, meta=meta, answers=answers, dtype=dtype,
                                       compression=compression)
    if on_progress:
        on_progress(total, total)
    trials.sort(key=lambda d: (d["participant"], d["trial"]))
    return SimStudyResult(files=[data_dir / f"{r.id}.h5" for r in rows], trials=trials, steps=total,
                          wall_s=time.perf_counter() - t0, schedule_meta=meta, batches=[timing])


def summary_by_mode(trials: list[dict], mode_order: list[str]) -> list[dict]:
    """Mean RMS, conflict, NFI and BalancedScore per mode (BalancedScore normalised over all trials given)."""
    from softnash_study.analysis.metrics import balanced_scores

    rms = np.array([t["rms_mm"] for t in trials])
    conf = np.array([t["conflict_J"] for t in trials])
    bs = balanced_scores(rms, conf) if trials else np.array([])
    out = []
    for m in mode_order:
        idx = [i for i, t in enumerate(trials) if t["mode"] == m]
        if not idx:
            continue
        nfi = np.array([trials[i]["nfi"] for i in idx])
        taus = {float(trials[i]["tau"]) for i in idx}
        out.append({"mode": m, "tau": taus.pop() if len(taus) == 1 else math.nan, "n": len(idx), "rms_mm": float(rms[idx].mean()),
                    "conflict_J": float(conf[idx].mean()),
                    "nfi": float(np.nanmean(nfi)) if np.isfinite(nfi).any() else math.nan,
                    "balanced_score": float(bs[idx].mean())})
    return out
