"""The terminal report of ``softnash calibrate`` (rich tables)."""

from __future__ import annotations

import math

from softnash_study.calibration.run import CalibrationResult, interval


def print_report(res: CalibrationResult, console) -> None:
    from rich.table import Table

    p = res.problem
    extra = 2 * len(p.params)
    t = Table(title=f"fitted values (loss {res.loss:.4g}; {res.requested} optimiser evaluations + {extra} for the "
                    f"sensitivity, {res.evaluations} of them simulated in this run on {res.where}, "
                    f"{res.wall_s:.1f} s)")
    for c in ("path", "value", "bounds", "+-2 sd", "flags"):
        t.add_column(c, justify="left" if c in ("path", "flags") else "right")
    for j, par in enumerate(p.params):
        v = res.values[par.path]
        lo, hi = interval(par, par.to_unit(v), res.sensitivity.sd_unit[j])
        flags = [f for f, on in (("on a bound", res.on_bound[j]), ("not pinned down", not res.sensitivity.pinned[j])) if on]
        t.add_row(par.path, f"{v:.4g}", f"{par.low:g}..{par.high:g}{' log' if par.log else ''}", f"{lo:.4g}..{hi:.4g}",
                  ", ".join(flags))
    if res.note:
        console.print(f"Note: {res.note}", highlight=False, markup=False)
    console.print(t)
    f = Table(title="targets vs simulated (z = (simulated - target) / scale)")
    for c in ("mode", "metric", "role", "target", "95 % interval", "simulated", "z", "within"):
        f.add_column(c, justify="right")
    for r in res.rows:
        g = lambda x: "-" if not math.isfinite(x) else f"{x:.4g}"  # noqa: E731
        f.add_row(r["mode"], r["metric"], r["role"], g(r["target"]), f"{g(r['target_low'])}..{g(r['target_high'])}",
                  g(r["simulated"]), g(r["z"]), "yes" if r["within"] else "no")
    console.print(f)
    weak = [par.path for par, ok in zip(p.params, res.sensitivity.pinned) if not ok]
    plain = dict(highlight=False, markup=False)
    if weak:
        console.print(f"The targets do not pin down: {', '.join(weak)} "
                      "(their +-2 sd interval is wider than half the bounds).", **plain)
    console.print(f"calibrated protocol: {res.out}", **plain)
    console.print(f"report: {res.folder}/fit_table.csv, sensitivity.csv, {', '.join(x.name for x in res.figures)}",
                  **plain)
