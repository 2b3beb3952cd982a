"""One calibration run: check the inputs, fit, and write the calibrated protocol and the report."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

from softnash_study.calibration import report
from softnash_study.calibration.edit import edit_protocol_text
from softnash_study.calibration.fit import EvalStore, Evaluator, Problem, decode_means, make_plan, optimise, population_size
from softnash_study.calibration.spec import apply_values, check_spec, parse_spec, protocol_data, resolve
from softnash_study.calibration.targets import METRICS, load_targets
from softnash_study.clock import now_iso
from softnash_study.config.protocol import load_protocol, parse_protocol
from softnash_study.simulator import MODEL_REVISION
from softnash_study.errors import InputError


@dataclass
class CalibrationResult:
    out: Path
    folder: Path
    values: dict  # path -> fitted value
    loss: float
    evaluations: int  # new simulations in this run (optimiser and sensitivity)
    requested: int  # evaluations the optimiser asked for (new or from the folder)
    rows: list
    sensitivity: report.Sensitivity
    on_bound: list
    figures: list
    wall_s: float
    problem: Problem
    where: str = "this process"  # where the evaluations ran
    note: str = ""


def _hold_out(items: Sequence[str]) -> tuple[str, ...]:
    out = []
    for it in items:
        for m in (x.strip() for x in it.split(",")):
            if m and m not in METRICS:
                raise InputError(f"--hold-out: unknown metric {m!r} (one of {', '.join(METRICS)})")
            if m:
                out.append(m)
    return tuple(out)


def calibrate(protocol_path: Path, *, target: Path, free: Sequence[str], studies: int = 2,
              participants: Optional[int] = None, seed: Optional[int] = None, budget: int = 60,
              out: Optional[Path] = None, hold_out: Sequence[str] = (), scheduler: Optional[str] = None,
              workers: int = 1, on_eval: Optional[Callable[[Problem], None]] = None) -> CalibrationResult:
    """Fit ``free`` to ``target`` (docs/calibration.md). Evaluations run in this process
    (``workers=1``), on a LocalCluster of ``workers`` processes (0: one per core), or on the
    Dask cluster at ``scheduler``; the result is the same on any of them."""
    t0 = time.perf_counter()
    lp = load_protocol(protocol_path)
    table = load_targets(target, modes=lp.protocol.mode_names)
    params = tuple(parse_spec(free))
    check_spec(lp.protocol, params)
    held = _hold_out(hold_out)
    fit_metrics = tuple(m for m in table.metrics if m not in held)
    if not fit_metrics:
        raise InputError(f"--hold-out: every metric of the table is held out ({', '.join(table.metrics)}); none left to fit")
    if budget < 1:
        raise InputError(f"--budget: must be >= 1, got {budget}")
    if workers < 0:
        raise InputError(f"--workers: must be >= 0, got {workers}")
    population_size(budget, len(params))
    seed = lp.protocol.study.seed if seed is None else int(seed)
    if participants is None:
        participants = max([t.n for t in table.targets if t.n] or [12])
    out = Path(out) if out is not None else Path(f"{Path(protocol_path).stem}-calibrated.yaml")
    if out.resolve() == Path(protocol_path).resolve():
        raise InputError(f"--out: {out} is the input protocol; the calibrated protocol needs a new file")
    folder = out.parent / f"{out.stem}.calibration"
    args = {"protocol_sha256": lp.sha256, "simulator_model": MODEL_REVISION, "target_sha256": table.sha256,
            "studies": studies,
            "participants": participants, "seed": seed, "budget": budget, "hold_out": list(held),
            "free": [[p.path, p.low, p.high, p.log] for p in params]}
    plan = make_plan(lp, studies=studies, participants=participants, seed=seed)
    store = EvalStore(folder, args)
    with Evaluator(plan, scheduler=scheduler, workers=workers) as evaluator:
        evaluator.connect()
        problem = Problem(lp, params, table, fit_metrics, plan, store, evaluator=evaluator, on_eval=on_eval)
        u = optimise(problem, budget=budget, seed=seed)
        requested = problem.lookups
        best = store.get(u)
        sens = report.sensitivity(problem, u)
        where = ("this process" if evaluator.local else
                 f"{evaluator.n_workers} dask worker(s){' at ' + scheduler if scheduler else ''}")
        note = evaluator.note
    problem.evaluator = None
    rows = report.fit_rows(problem, decode_means(best))
    values = problem.values(u)
    flags = report.on_bound(problem, u)
    proto, written = apply_values(lp.protocol, params, values)
    old = protocol_data(lp.protocol)
    header = _header(lp, table, params, values, flags, sens, best["loss"], requested, problem, studies, participants,
                     seed, budget, fit_metrics, held)
    text = edit_protocol_text(lp.text, [(resolve(old, p.path), written[p.path]) for p in params],
                              protocol_data(proto), header=header)
    if parse_protocol(text, source=str(out)) != proto:  # the edit must give exactly the fitted protocol
        raise InputError(f"--out: the calibrated text of {out} does not reproduce the fitted values")
    from softnash_study.storage.atomic import atomic_write_text

    atomic_write_text(out, text)
    atomic_write_text(folder / "fit_table.csv", report.fit_table_csv(rows))
    atomic_write_text(folder / "sensitivity.csv", _sens_csv(params, values, sens, flags))
    figs = report.figure(rows, lp.protocol.mode_names, folder / "fit", title=f"{lp.protocol.study.name}: targets "
                         f"vs simulated ({studies} x {participants} simulated participants, loss {best['loss']:.3g})")
    return CalibrationResult(out=out, folder=folder, values=dict(zip([p.path for p in params], values)),
                             loss=best["loss"], evaluations=problem.evaluations, requested=requested, rows=rows,
                             sensitivity=sens, on_bound=flags, figures=figs, wall_s=time.perf_counter() - t0,
                             problem=problem, where=where, note=note)


def interval(p, u: float, sd: float) -> tuple[float, float]:
    """The +-2 sd interval of a fitted value (in the value's own units)."""
    if not math.isfinite(sd):
        return (p.low, p.high)
    return (max(p.low, p.from_unit(u - 2 * sd)), min(p.high, p.from_unit(u + 2 * sd)))


def _header(lp, table, params, values, flags, sens, loss, requested, problem, studies, participants, seed, budget,
            fit_metrics, held) -> list[str]:
    lines = [f"Calibrated by `softnash calibrate` on {now_iso()} (docs/calibration.md)",
             f"from protocol {Path(lp.path).name if lp.path else '?'} sha256 {lp.sha256}",
             f"target table {Path(table.source).name} sha256 {table.sha256}",
             f"loss {loss:.6g} over {sum(t.metric in fit_metrics for t in table.targets)} targets "
             f"({', '.join(fit_metrics)}); held out: {', '.join(held) or 'none'}",
             f"budget {budget} evaluations ({requested} made), {studies} simulated studies x {participants} "
             f"participants, seed {seed} (common random numbers)"]
    for p, v, fl, sd in zip(params, values, flags, sens.sd_unit):
        lo, hi = interval(p, p.to_unit(v), sd)
        lines.append(f"  {p.path} = {v:.6g} (bounds {p.low:g}..{p.high:g}{', log' if p.log else ''}; "
                     f"+-2 sd {lo:.4g}..{hi:.4g}){' ON A BOUND' if fl else ''}"
                     f"{'' if sens.pinned[params.index(p)] else ' NOT PINNED DOWN by the targets'}")
    return lines + [""]


def _sens_csv(params, values, sens, flags) -> str:
    head = "path,value,low,high,log,sd_unit,pinned,on_bound," + ",".join(f"d[{r}]" for r in sens.rows)
    lines = [head]
    for j, (p, v) in enumerate(zip(params, values)):
        lines.append(",".join([p.path, f"{v:.6g}", f"{p.low:g}", f"{p.high:g}", str(p.log).lower(),
                               f"{sens.sd_unit[j]:.4g}", str(sens.pinned[j]).lower(), str(flags[j]).lower()]
                              + [f"{x:.4g}" for x in sens.jacobian[:, j]]))
    return "\n".join(lines) + "\n"
