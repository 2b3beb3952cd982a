"""``softnash power``: statistical power from many simulated studies, on dask.distributed.

For each sample size ``n`` of ``participants`` the driver simulates ``studies``
independent studies: ``n`` simulated participants on the protocol's counterbalanced
schedule, every trial through the metrics-only fast path
(:func:`softnash_study.simulator.fastpath.simulate_metrics`: the same servo step, safety layer,
simulated participant and metric definitions as ``softnash simulate``, without sample
files), then the planned analysis (:func:`softnash_study.analysis.planned.study_tests`).

Study ``i`` of size ``n`` depends only on ``(protocol, seed, n, i)``: its seed is
``SeedSequence([seed, n, i])`` (:func:`study_seed`), which seeds its schedule and its
participants.  So the results are the same whatever the number of workers or chunks.

The studies are cut into chunks (``chunk_studies`` each), run as dask tasks on a
``LocalCluster`` (one single-threaded worker process per core) or on the cluster at
``scheduler``.  Each finished chunk is saved at once under ``out_dir/chunks/``; a rerun
with the same arguments (checked against ``out_dir/power-args.json``) skips them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from softnash_study import __version__
from softnash_study.errors import InputError, SessionInterrupted
from softnash_study.simulator import MODEL_REVISION
from softnash_study.simulator.cluster import check_workers, close, dask_client

ARGS_FILE = "power-args.json"
CHUNK_DIR = "chunks"
MAX_STUDIES = 100_000


def study_seed(seed: int, n: int, index: int) -> int:
    """Seed of study ``index`` (0-based) of size ``n``: from ``SeedSequence([seed, n, index])``, in [0, 2**31)."""
    return int(np.random.SeedSequence([int(seed), int(n), int(index)]).generate_state(1)[0] >> 1)


def default_chunk_studies(studies: int) -> int:
    """Studies per task: about 20 chunks per sample size, 1 to 10 studies each (independent of the workers)."""
    return max(1, min(10, studies // 20))


# --------------------------------------------------------------------------- one study (runs on a worker)

_GAINS: dict = {}


def _gains(loaded):
    from softnash_study.control.modes import compute_gains

    if loaded.sha256 not in _GAINS:
        _GAINS[loaded.sha256] = compute_gains(loaded.protocol)
    return _GAINS[loaded.sha256]


#: trials per compiled batch: two participants' (the step loop's fixed work per step is shared by more trials,
#: ~10 % less CPU per trial than one participant's 8; larger batches only add memory, 2.9 MB per trial)
BATCH_TRIALS = 16


def simulate_study_metrics(loaded, n: int, seed: int, *, participants: Optional[Sequence[str]] = None) -> list[dict]:
    """Every trial's metrics of one simulated study of ``n`` participants (schedule and participants from ``seed``),
    participant by participant in the schedule's order; ``participants``: only those IDs (a share of the study)."""
    from softnash_study.simulator.fastpath import simulate_metrics
    from softnash_study.config.schedule import make_schedule
    from softnash_study.simulator.batch import TrialSpec
    from softnash_study.simulator.participant import participant_seed

    p = loaded.protocol
    sched = make_schedule(loaded, participants=n, seed=seed)
    specs = []
    for row in sched.participants:
        if participants is None or row.id in participants:
            ps = participant_seed(seed, row.id)
            specs += [TrialSpec(participant=row.id, participant_seed=ps, trial_index=i + 1, mode=t.mode,
                                trial_seed=int(t.seed)) for i, t in enumerate(row.trials)]
    # a trial's metrics do not depend on the batch it runs in (every random stream is its own)
    return [{"participant": spec.participant, "mode": spec.mode, "complete": m.complete, "rms_mm": m.rms_mm,
             "conflict_J": m.conflict_J, "nfi": m.nfi}
            for spec, m in zip(specs, simulate_metrics(p, specs, gains=_gains(loaded), batch=BATCH_TRIALS))]


def run_chunk(loaded, n: int, seed: int, start: int, stop: int) -> list[dict]:
    """Simulate and analyse studies ``start .. stop-1`` of size ``n`` (a dask task)."""
    from softnash_study.analysis.planned import planned_contrasts, study_tests

    contrasts = planned_contrasts(loaded.protocol)
    modes = loaded.protocol.mode_names
    out = []
    for i in range(start, stop):
        s = study_seed(seed, n, i)
        res = study_tests(simulate_study_metrics(loaded, n, s), modes=modes, contrasts=contrasts)
        out.append({"index": i, "seed": s, **res})
    return out


# --------------------------------------------------------------------------- the driver


@dataclass
class PowerResult:
    out_dir: Path
    power: dict  # the content of power.json
    files: list[Path]
    studies_run: int  # in this call (the rest came from saved chunks)
    studies_total: int
    workers: int


def _check_args(participants: Sequence[int], studies: int, alpha: float) -> list[int]:
    ns = list(participants)
    if not ns:
        raise InputError("--participants: give at least one sample size, e.g. 8,12,16")
    for n in ns:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError(f"--participants: every sample size must be an integer >= 2, got {n!r}")
    if len(set(ns)) != len(ns):
        raise InputError(f"--participants: sample sizes must be distinct, got {','.join(map(str, ns))}")
    if not 1 <= studies <= MAX_STUDIES:
        raise InputError(f"--studies: must be between 1 and {MAX_STUDIES}, got {studies}")
    if not (isinstance(alpha, (int, float)) and 0 < alpha < 1):
        raise InputError(f"--alpha: must lie in (0, 1), got {alpha}")
    return sorted(int(n) for n in ns)


def _saved_args(out: Path, args: dict) -> None:
    """Write the arguments of a new analysis, or check them against those saved in ``out``."""
    from softnash_study.storage.atomic import atomic_write_text

    path = out / ARGS_FILE
    if path.exists():
        try:
            saved = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"--out: {path} is unreadable ({exc}); choose another folder") from None
        if saved.get("simulator_model") != args["simulator_model"]:
            raise InputError(f"--out: {out} holds results of simulator model revision "
                             f"{saved.get('simulator_model', 1)}, this is revision {args['simulator_model']} "
                             "(the simulated numbers changed); they cannot be continued: choose another folder")
        for key, value in args.items():
            if saved.get(key) != value:
                raise InputError(f"--out: {out} holds a power analysis with other arguments ({key}: saved "
                                 f"{saved.get(key)!r}, now {value!r}); rerun with the saved ones to continue, "
                                 "or choose another folder")
        return
    if out.exists() and any(out.iterdir()):
        raise InputError(f"--out: {out} is not empty and holds no power analysis; choose a new folder")
    atomic_write_text(path, json.dumps(args, indent=2) + "\n")


def _chunk_path(out: Path, n: int, start: int) -> Path:
    return out / CHUNK_DIR / f"n{n:04d}_{start:06d}.json"


def _load_chunk(path: Path, n: int, start: int, stop: int) -> Optional[list]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # a damaged chunk is simply run again
    if doc.get("n") != n or [s["index"] for s in doc.get("studies", [])] != list(range(start, stop)):
        return None
    return doc["studies"]


def run_power(loaded, *, participants: Sequence[int], studies: int, out_dir: Path, seed: Optional[int] = None,
              alpha: float = 0.05, scheduler: Optional[str] = None, workers: int = 0,
              chunk_studies: Optional[int] = None,
              on_progress: Optional[Callable[[int, int], None]] = None) -> PowerResult:
    """Run (or continue) a power analysis into ``out_dir``; see the module docstring."""
    from softnash_study.analysis.power_report import write_outputs
    from softnash_study.analysis.planned import planned_contrasts

    if loaded.protocol.tuning is not None:
        raise InputError(f"{loaded.path}: tuning: `softnash power` simulates studies of fixed modes, not adaptive "
                         "ones (their TUNE trials); remove the tuning block to plan the fixed-mode study")
    ns = _check_args(participants, studies, alpha)
    seed = loaded.protocol.study.seed if seed is None else int(seed)
    if seed < 0:
        raise InputError(f"--seed: must be >= 0, got {seed}")
    chunk = int(chunk_studies or default_chunk_studies(studies))
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a folder")
    args = {"protocol_sha256": loaded.sha256, "simulator_model": MODEL_REVISION, "participants": ns,
            "studies": int(studies), "seed": seed,
            "chunk_studies": chunk, "software": f"softnash-study {__version__}"}
    out.mkdir(parents=True, exist_ok=True)
    _saved_args(out, args)
    (out / CHUNK_DIR).mkdir(exist_ok=True)
    plan = [(n, s, min(studies, s + chunk)) for n in ns for s in range(0, studies, chunk)]
    results: dict[tuple, list] = {}
    for n, a, b in plan:
        saved = _load_chunk(_chunk_path(out, n, a), n, a, b)
        if saved is not None:
            results[(n, a)] = saved
    total = len(ns) * studies
    done = sum(len(v) for v in results.values())
    if on_progress:
        on_progress(done, total)
    # the largest studies first: the last tasks to finish are then the shortest, and no worker waits long for one
    todo = sorted(((n, a, b) for n, a, b in plan if (n, a) not in results), key=lambda t: (-t[0], t[1]))
    n_workers = 0
    if todo:
        n_workers = _run_chunks(loaded, seed, todo, out, results, scheduler, workers,
                                lambda k: on_progress(k, total) if on_progress else None, done)
    by_n = {n: [s for (m, a), v in sorted(results.items()) if m == n for s in v] for n in ns}
    contrasts = planned_contrasts(loaded.protocol)
    power, files = write_outputs(out, loaded, by_n, contrasts, alpha=alpha, seed=seed, studies=studies)
    return PowerResult(out, power, files, total - done, total, n_workers)


def _run_chunks(loaded, seed, todo, out, results, scheduler, workers, progress, done) -> int:
    from softnash_study.storage.atomic import atomic_write_text

    client, cluster = dask_client(scheduler, workers, command="power")
    futures = []
    before = done
    try:
        from distributed import as_completed

        n_workers = check_workers(client, scheduler)
        futures = [client.submit(run_chunk, loaded, n, seed, a, b, key=f"softnash-power-{loaded.sha256[:12]}-{seed}-n{n}-{a}",
                                 pure=False) for n, a, b in todo]
        span = {f.key: t for f, t in zip(futures, todo)}
        for fut in as_completed(futures):
            n, a, b = span[fut.key]
            studies = fut.result()
            atomic_write_text(_chunk_path(out, n, a), json.dumps({"n": n, "studies": studies}) + "\n")
            results[(n, a)] = studies
            done += len(studies)
            progress(done)
        return n_workers
    except KeyboardInterrupt:
        # counted from the files: the interrupt may fall between a chunk's write and its count
        saved = before + sum(len(c) for n, a, b in todo if (c := _load_chunk(_chunk_path(out, n, a), n, a, b)))
        raise SessionInterrupted(f"interrupted: {saved} studies are saved in {out}; run the same command again to "
                                 "continue") from None
    finally:
        for f in futures:
            f.cancel()
        close(client, cluster)
