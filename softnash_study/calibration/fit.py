"""The fit: a documented loss over common random numbers, minimised by differential evolution.

Loss (docs/calibration.md), over the targets used in the fit (all but ``--hold-out``)::

    L(theta) = sum_{m,k} ((mu_mk(theta) - y_mk) / s_mk)^2

``y_mk`` is the target mean of metric ``k`` in mode ``m``, ``s_mk`` its scale
(:mod:`.targets`), and ``mu_mk(theta)`` the simulated mean of participant means,
pooled over ``K`` simulated studies of ``P`` participants.

Common random numbers: the ``K`` studies, their schedules, participant seeds and
trial seeds are fixed once (from ``--seed``) and reused at every evaluation; only
the free values change.  Every random draw of a participant is a uniform variate
mapped into the (moved) population range, so ``mu(theta)`` has no evaluation-to-
evaluation noise and is piecewise smooth in ``theta``.

Optimiser: :func:`scipy.optimize.differential_evolution` (bounded, derivative-free,
robust to the remaining jumps: a deviation that starts or not, a trial that aborts),
seeded with ``--seed``, ``polish`` off, the population and number of generations
chosen so that at most ``--budget`` evaluations are made; the protocol's own values
(clipped into the bounds) are one member of the first population.  Log-scaled
parameters are searched in ``log(value)``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from softnash_study.calibration.spec import FreeParam, apply_values, get_value, protocol_data, resolve
from softnash_study.calibration.targets import METRICS, TargetTable
from softnash_study.config.protocol import LoadedProtocol, Protocol
from softnash_study.errors import InputError

FAIL_LOSS = 1e12  # an evaluation whose simulated mean is not finite (e.g. every trial aborted)


@dataclass(frozen=True)
class Plan:
    """The common random numbers: per simulated study, its trial specs."""

    studies: tuple[tuple, ...]  # per study: tuple of TrialSpec
    participants: int


def make_plan(loaded: LoadedProtocol, *, studies: int, participants: int, seed: int) -> Plan:
    from softnash_study.config.schedule import make_schedule
    from softnash_study.simulator.batch import TrialSpec
    from softnash_study.simulator.participant import participant_seed

    if studies < 1:
        raise InputError(f"--studies: must be >= 1, got {studies}")
    if participants < 2:
        raise InputError(f"--participants: must be >= 2, got {participants}")
    out = []
    for k in range(studies):
        s_k = int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0] & 0x7FFFFFFF)
        sched = make_schedule(loaded, participants=participants, seed=s_k)
        out.append(tuple(TrialSpec(participant=f"S{k}-{r.id}", participant_seed=participant_seed(s_k, r.id),
                                   trial_index=i + 1, mode=t.mode, trial_seed=int(t.seed))
                         for r in sched.participants for i, t in enumerate(r.trials)))
    return Plan(tuple(out), participants)


def simulate_means(protocol: Protocol, plan: Plan, *, batch_trials: int = 24) -> dict[tuple[str, str], tuple]:
    """``{(mode, metric): (mean of participant means, their SE, number of participants)}`` pooled over the studies.

    Every trial runs through the metrics-only fast path of ``softnash power``
    (:func:`softnash_study.simulator.fastpath.simulate_metrics`: the servo step, safety layer,
    simulated participant and metrics of ``softnash simulate``, without sample records).
    BalancedScore is normalised within each simulated study (as in ``softnash analyze``).
    """
    from softnash_study.analysis.metrics import balanced_scores
    from softnash_study.control.modes import compute_gains
    from softnash_study.simulator.fastpath import simulate_metrics

    gains = compute_gains(protocol)
    pmeans: dict[tuple[str, str], list[float]] = {}
    for specs in plan.studies:
        sums = simulate_metrics(protocol, specs, gains=gains, batch=batch_trials)
        rows = [{"participant": sp.participant, "mode": sp.mode, "complete": m.complete, "rms_mm": m.rms_mm,
                 "conflict_J": m.conflict_J, "nfi": m.nfi} for sp, m in zip(specs, sums)]
        bs = balanced_scores(np.array([r["rms_mm"] for r in rows]), np.array([r["conflict_J"] for r in rows]))
        for r, b in zip(rows, bs):
            r["balanced_score"] = float(b)
        per: dict[tuple[str, str, str], list[float]] = {}
        for r in rows:
            if not r["complete"]:
                continue
            for m in METRICS:
                if math.isfinite(r[m]):
                    per.setdefault((r["mode"], m, r["participant"]), []).append(r[m])
        for (mode, m, _), v in per.items():
            pmeans.setdefault((mode, m), []).append(float(np.mean(v)))
    out = {}
    for key, v in pmeans.items():
        a = np.array(v)
        se = float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else math.nan
        out[key] = (float(a.mean()), se, len(a))
    return out


class Evaluator:
    """The simulated means of many protocols on one plan: in this process, or as tasks on Dask.

    ``workers == 1`` and no ``scheduler``: in this process. Otherwise one task per protocol on
    the cluster at ``scheduler`` or on a LocalCluster of ``workers`` processes (0: one per
    core), as ``softnash power`` runs its studies. A result depends only on (protocol, plan),
    so it is the same on any number of workers.
    """

    def __init__(self, plan: Plan, *, scheduler: Optional[str] = None, workers: int = 1):
        self.plan = plan
        self.scheduler = scheduler
        self.workers = int(workers)
        if self.workers < 0:
            raise InputError(f"--workers: must be >= 0, got {workers}")
        self._client = self._cluster = self._plan_f = None
        self.n_workers = 1
        self.note = ""
        if not scheduler and self.workers == 0:
            import importlib.util

            if importlib.util.find_spec("distributed") is None:  # no 'power' extra: one process, same results
                self.workers = 1
                self.note = ("dask is not installed (the 'power' extra): the evaluations run in this process, "
                             "one at a time")

    @property
    def local(self) -> bool:
        return not self.scheduler and self.workers == 1

    def _connect(self):
        from softnash_study.simulator.cluster import check_workers, dask_client

        self._client, self._cluster = dask_client(self.scheduler, self.workers, command="calibrate")
        self.n_workers = check_workers(self._client, self.scheduler)
        self._plan_f = self._client.scatter(self.plan, broadcast=True)

    def connect(self) -> None:
        """Reach the cluster now (a bad ``--scheduler`` fails before any evaluation); nothing when local."""
        if not self.local and self._client is None:
            self._connect()

    def means(self, protocols: Sequence[Protocol]) -> list[dict]:
        if self.local or len(protocols) == 0:
            return [simulate_means(p, self.plan) for p in protocols]
        self.connect()
        futures = self._client.map(simulate_means, list(protocols), [self._plan_f] * len(protocols), pure=False)
        try:
            return self._client.gather(futures)
        except BaseException:
            for f in futures:
                f.cancel()
            raise

    def close(self) -> None:
        if self._client is not None:
            from softnash_study.simulator.cluster import close

            close(self._client, self._cluster)
            self._client = self._cluster = None

    def __enter__(self) -> "Evaluator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def loss_of(means: dict, table: TargetTable, fit_metrics: Sequence[str]) -> float:
    """L = sum ((mu - y) / s)^2 over the fitted targets; FAIL_LOSS if a simulated mean is missing."""
    total = 0.0
    for t in table.targets:
        if t.metric not in fit_metrics:
            continue
        mu = means.get((t.mode, t.metric), (math.nan,))[0]
        if not math.isfinite(mu):
            return FAIL_LOSS
        total += ((mu - t.mean) / t.scale) ** 2
    return float(total)


class EvalStore:
    """Evaluations saved as JSON lines in ``folder/evaluations.jsonl``, with the run's arguments in ``run.json``.

    A rerun with the same arguments replays the optimiser (it is seeded) and takes every
    evaluation it has made before from the file; different arguments are refused.
    """

    def __init__(self, folder: Path, args: dict):
        self.folder = Path(folder)
        self.path = self.folder / "evaluations.jsonl"
        self.cache: dict[tuple, dict] = {}
        run = self.folder / "run.json"
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--out: cannot create {self.folder} ({exc.strerror or exc})") from None
        if run.exists():
            old = json.loads(run.read_text("utf-8"))
            diff = [k for k in sorted(set(old) | set(args)) if k != "budget" and old.get(k) != args.get(k)]
            if diff:
                raise InputError(f"--out: {self.folder} holds evaluations of a different calibration "
                                 f"({', '.join(diff)} differ); choose another --out or remove that folder")
        else:
            from softnash_study.storage.atomic import atomic_write_text

            atomic_write_text(run, json.dumps(args, indent=1, sort_keys=True) + "\n")
        if self.path.exists():
            for line in self.path.read_text("utf-8").splitlines():
                try:
                    e = json.loads(line)
                except json.JSONDecodeError:  # a line cut by an interrupted run
                    continue
                self.cache[self.key(e["x"])] = e

    @staticmethod
    def key(x) -> tuple:
        return tuple(float(v).hex() for v in x)

    def get(self, x) -> Optional[dict]:
        return self.cache.get(self.key(x))

    def put(self, x, means: dict, loss: float) -> dict:
        e = {"x": [float(v) for v in x], "loss": loss,
             "means": {f"{k[0]}/{k[1]}": list(v) for k, v in sorted(means.items())}}
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(e) + "\n")
            f.flush()
        self.cache[self.key(x)] = e
        return e


def decode_means(e: dict) -> dict[tuple[str, str], tuple]:
    return {tuple(k.split("/", 1)): tuple(v) for k, v in e["means"].items()}


@dataclass
class Problem:
    loaded: LoadedProtocol
    params: tuple[FreeParam, ...]
    table: TargetTable
    fit_metrics: tuple[str, ...]
    plan: Plan
    store: EvalStore
    evaluator: Optional[Evaluator] = None  # None: in this process
    evaluations: int = 0  # new simulations made by this run
    lookups: int = 0
    best: float = math.inf
    on_eval: Optional[Callable[["Problem"], None]] = None
    history: list = field(default_factory=list)

    def values(self, u) -> list[float]:
        return [p.from_unit(float(v)) for p, v in zip(self.params, u)]

    def prefetch(self, us) -> None:
        """Simulate every point of ``us`` not yet in the store, all at once (on the cluster when there is one)."""
        todo: dict[tuple, np.ndarray] = {}
        for u in us:
            if self.store.get(u) is None:
                todo.setdefault(self.store.key(u), np.asarray(u, dtype=float))
        if not todo:
            return
        points = list(todo.values())
        protos = [apply_values(self.loaded.protocol, self.params, self.values(u))[0] for u in points]
        ev = self.evaluator or Evaluator(self.plan)
        for u, means in zip(points, ev.means(protos)):
            self.store.put(u, means, loss_of(means, self.table, self.fit_metrics))
            self.evaluations += 1

    def evaluate(self, u) -> dict:
        self.prefetch([u])
        e = self.store.get(u)
        self.lookups += 1
        self.history.append((e["loss"], list(e["x"])))
        self.best = min(self.best, e["loss"])
        if self.on_eval:
            self.on_eval(self)
        return e

    def start(self) -> np.ndarray:
        data = protocol_data(self.loaded.protocol)
        u = []
        for p in self.params:
            lo, hi = p.unit_bounds
            v = get_value(data, resolve(data, p.path))
            u.append(min(max(p.to_unit(v) if v > 0 or not p.log else lo, lo), hi))
        return np.array(u)


def population_size(budget: int, dims: int) -> tuple[int, int]:
    """(popsize multiplier, generations after the first) so that every generation's evaluations fit the budget.

    scipy's population has ``max(5, popsize * dims)`` members; ``(generations + 1)`` of them are evaluated.
    """
    mult = max(1, max(5, min(15 * dims, budget // 4)) // dims)
    n = max(5, mult * dims)
    if n > budget:
        raise InputError(f"--budget: {budget} evaluations are too few for {dims} free values (at least {n})")
    return mult, budget // n - 1


def optimise(problem: Problem, *, budget: int, seed: int) -> np.ndarray:
    """Differential evolution within ``budget`` evaluations; returns the best point evaluated (unit coords)."""
    from scipy.optimize import differential_evolution

    dims = len(problem.params)
    mult, gens = population_size(budget, dims)
    bounds = [p.unit_bounds for p in problem.params]

    failed: list[BaseException] = []

    def mapper(func, xs):  # the whole generation at once (``updating='deferred'``), on the cluster if any
        try:
            problem.prefetch(xs)
            return [func(x) for x in xs]
        except (TypeError, ValueError) as exc:  # scipy turns these into a RuntimeError about the map: keep ours
            failed.append(exc)
            raise

    try:
        differential_evolution(lambda u: problem.evaluate(u)["loss"], bounds, seed=seed, popsize=mult, maxiter=gens,
                               init="latinhypercube", polish=False, tol=0.0, atol=0.0, x0=problem.start(),
                               updating="deferred", workers=mapper, mutation=(0.5, 1.0), recombination=0.7)
    except RuntimeError:
        if failed:
            raise failed[0] from None
        raise
    return np.array(min(problem.history)[1])
