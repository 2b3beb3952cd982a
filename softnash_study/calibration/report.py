"""The report of a calibration: sensitivity (identifiability), fit table, figure, calibrated protocol.

Sensitivity: the finite-difference Jacobian of the standardised residuals
``r_i = (mu_i - y_i) / s_i`` of the fitted targets with respect to the free values in
the optimiser's coordinates ``u`` (``log(value)`` for log parameters), central
differences with step ``h_j = 0.02 (u_hi - u_lo)`` (one-sided at a bound).  With
``J = U S V'``, the Gauss-Newton covariance of the estimate is ``C = V S^-2 V'`` and
``sd_j = sqrt(C_jj)`` (infinite along a direction the targets do not change).  A
value is *pinned down* when its +-2 sd interval is narrower than half its bound
range: ``4 sd_j < (u_hi - u_lo) / 2``.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from softnash_study.calibration.fit import Problem, decode_means
from softnash_study.calibration.targets import METRICS
from softnash_study.storage.atomic import atomic_write_figure

STEP = 0.02
BOUND_TOL = 1e-3  # a fitted value within this share of its bound range of a bound is flagged


@dataclass
class Sensitivity:
    jacobian: np.ndarray  # (targets, params) d r_i / d u_j
    rows: list[str]  # "MODE metric" of each target
    sd_unit: np.ndarray
    singular_values: np.ndarray
    pinned: list[bool]
    weakest: np.ndarray  # the direction in u the targets pin down least (unit vector)


def sensitivity(problem: Problem, u: np.ndarray) -> Sensitivity:
    fitted = [t for t in problem.table.targets if t.metric in problem.fit_metrics]
    dims = len(problem.params)
    J = np.zeros((len(fitted), dims))

    def scaled(x) -> np.ndarray:
        m = decode_means(problem.evaluate(x))
        return np.array([m.get((t.mode, t.metric), (math.nan,))[0] / t.scale for t in fitted])

    pairs = []
    for j, p in enumerate(problem.params):
        lo, hi = p.unit_bounds
        h = STEP * (hi - lo)
        up, dn = u.copy(), u.copy()
        up[j], dn[j] = min(u[j] + h, hi), max(u[j] - h, lo)
        pairs.append((up, dn))
    problem.prefetch([x for pair in pairs for x in pair])  # all 2 x dims points at once
    for j, (up, dn) in enumerate(pairs):
        J[:, j] = (scaled(up) - scaled(dn)) / (up[j] - dn[j])
    J = np.where(np.isfinite(J), J, 0.0)
    _, S, Vt = np.linalg.svd(J, full_matrices=True) if J.size else (None, np.zeros(0), np.eye(dims))
    S_full = np.zeros(dims)
    S_full[:len(S)] = S
    tiny = S_full.max(initial=0.0) * 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        inv2 = np.where(S_full > tiny, 1.0 / S_full ** 2, np.inf)
        var = np.array([np.sum(np.where(np.abs(Vt[:, j]) > 1e-12, Vt[:, j] ** 2 * inv2, 0.0)) for j in range(dims)])
    sd = np.sqrt(var)
    widths = np.array([p.unit_bounds[1] - p.unit_bounds[0] for p in problem.params])
    return Sensitivity(jacobian=J, rows=[f"{t.mode} {t.metric}" for t in fitted], sd_unit=sd,
                       singular_values=S_full, pinned=[bool(4 * s < w / 2) for s, w in zip(sd, widths)],
                       weakest=Vt[-1] if dims else np.zeros(0))


def fit_rows(problem: Problem, means: dict) -> list[dict]:
    """Target against simulated per mode and metric, with the standardised residual."""
    out = []
    for t in problem.table.targets:
        mu, se, n = means.get((t.mode, t.metric), (math.nan, math.nan, 0))
        lo, hi = t.interval
        out.append({"mode": t.mode, "metric": t.metric, "role": "fit" if t.metric in problem.fit_metrics else "held-out",
                    "target": t.mean, "target_low": lo, "target_high": hi, "scale": t.scale, "simulated": mu,
                    "simulated_se": se, "z": (mu - t.mean) / t.scale, "within": bool(lo <= mu <= hi)})
    return out


def fit_table_csv(rows: Sequence[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def on_bound(problem: Problem, u: np.ndarray) -> list[bool]:
    out = []
    for p, x in zip(problem.params, u):
        lo, hi = p.unit_bounds
        out.append(bool(min(x - lo, hi - x) <= BOUND_TOL * (hi - lo)))
    return out


def figure(rows: Sequence[dict], modes: Sequence[str], path_stem: Path, *, title: str) -> list[Path]:
    """Targets (black, 95 % interval) and simulated means (+-1.96 SE) per mode, one panel per metric."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [m for m in METRICS if any(r["metric"] == m for r in rows)]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics) + 0.6, 3.6), squeeze=False)
    x = np.arange(len(modes))
    for ax, m in zip(axes[0], metrics):
        rs = {r["mode"]: r for r in rows if r["metric"] == m}
        xi = [i for i, mode in enumerate(modes) if mode in rs]
        rr = [rs[modes[i]] for i in xi]
        held = rr[0]["role"] == "held-out"
        t = np.array([r["target"] for r in rr])
        ax.errorbar(np.array(xi) - 0.12, t, yerr=[t - [r["target_low"] for r in rr], [r["target_high"] for r in rr] - t],
                    fmt="o", color="black", capsize=3, label="target (95 % interval)")
        s = np.array([r["simulated"] for r in rr])
        se = np.array([r["simulated_se"] for r in rr])
        ax.errorbar(np.array(xi) + 0.12, s, yerr=1.96 * np.nan_to_num(se), fmt="s", color="tab:orange" if held else "tab:blue",
                    capsize=3, label="simulated, held out (prediction)" if held else "simulated (fitted)")
        ax.set_xticks(x, modes, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{m} (held out)" if held else m, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = []
    for ext in ("png", "pdf", "svg"):
        p = path_stem.with_suffix(f".{ext}")
        atomic_write_figure(fig, p, dpi=130)
        out.append(p)
    plt.close(fig)
    return out
