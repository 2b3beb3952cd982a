"""``analyze`` on an adaptive study: the recommended tau per participant, their distribution, the figures.

The comparison trials (the comparison mode against RECOMMENDED, each participant's own
recommended tau) are the modes of the usual analysis (:func:`~softnash_study.analysis.analyze.analyze_table`
drops the TUNE trials from it, so its paired tests are recommended tau against CLASSIC).
This module adds, from the files (through :mod:`softnash_study.storage`):

* per participant: the recommended tau with its posterior SD and 95 % range of the optimum
  (``/tuning``), the taus chosen in order, and the GP posterior of the objective J after the
  last tuning trial (rebuilt from the stored history, :mod:`softnash_study.tuning.history`);
* the distribution of the recommended taus (median, quartiles, range, geometric mean);
* figures: the tau chosen against the tuning trial, per participant, and the posterior at the
  end, one panel per participant.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from softnash_study.analysis.figures import OKABE_ITO, Figure, _plt, _save


def _tuning_of(pdata):
    """The protocol's tuning block of a participant file (None when it has none or cannot be parsed)."""
    from softnash_study.config.protocol import parse_protocol
    from softnash_study.errors import SoftNashError

    try:
        return parse_protocol(pdata.protocol_text).tuning
    except SoftNashError:
        return None


def participant_tuning(pdata) -> Optional[dict[str, Any]]:
    """One participant's tuning: choices, recommendation and the posterior at the end (None: not adaptive)."""
    from softnash_study.tuning import objective, optimiser
    from softnash_study.tuning.history import history, tune_trials

    tuning = _tuning_of(pdata)
    if tuning is None or not pdata.adaptive:
        return None
    taus, rows = history(tuning, pdata.trials)
    out: dict[str, Any] = {"participant": str(pdata.participant), "taus": taus,
                           "methods": [str(t.attrs.get("tuning_method", "")) for t in tune_trials(pdata.trials)],
                           "recommendation": pdata.tuning, "log_scale": tuning.parameter.log_scale,
                           "range": list(tuning.parameter.range)}
    usable = [i for i, r in enumerate(rows) if all(math.isfinite(v) for v in r.values())]
    if len(usable) >= 2:
        costs = list(objective.costs(tuning, [rows[i] for i in usable]))
        grid, mean, sd = optimiser.posterior(tuning, out["participant"], [taus[i] for i in usable], costs)
        out.update(costs=costs, cost_taus=[taus[i] for i in usable], grid=grid.tolist(), post_mean=mean.tolist(),
                   post_sd=sd.tolist())
    return out


def distribution(values: Sequence[float]) -> dict[str, Any]:
    """Median, quartiles, range and geometric mean of the recommended taus."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"n": 0}
    q1, med, q3 = np.quantile(x, [0.25, 0.5, 0.75])
    geo = float(np.exp(np.mean(np.log(x)))) if np.all(x > 0) else float("nan")
    return {"n": int(x.size), "median": float(med), "q1": float(q1), "q3": float(q3), "min": float(x.min()),
            "max": float(x.max()), "geometric_mean": geo}


def adaptive_block(files: Sequence[Path | str]) -> Optional[dict[str, Any]]:
    """The ``tuning`` block of stats.json, or None when no file is of an adaptive protocol."""
    from softnash_study.errors import SoftNashError
    from softnash_study.storage import read_participant

    people = []
    for f in files:
        try:
            info = participant_tuning(read_participant(f))
        except (SoftNashError, OSError):
            continue  # already listed as skipped by the study table
        if info is not None:
            people.append(info)
    if not people:
        return None
    rec = [(p["recommendation"] or {}).get("recommended_tau") for p in people]
    return {"participants": people, "recommended_tau": distribution([r for r in rec if r is not None]),
            "n_without_recommendation": sum(r is None for r in rec)}


def _log_axis(ax, block: dict) -> None:
    if block["participants"][0]["log_scale"]:
        ax.set_yscale("log")


def plot_tau_by_trial(block: dict, out_dir: Path, *, simulated: str = "") -> Figure:
    """The tau chosen against the tuning trial number, one line per participant, the recommendation at the end."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.8, 3.2))
    for i, p in enumerate(block["participants"]):
        c = OKABE_ITO[i % len(OKABE_ITO)]
        k = np.arange(1, len(p["taus"]) + 1)
        ax.plot(k, p["taus"], "-o", color=c, ms=3, lw=1, label=p["participant"])
        r = (p["recommendation"] or {}).get("recommended_tau")
        if r is not None:
            ax.plot([k[-1] + 1], [r], marker="*", ms=8, color=c, ls="none")
    _log_axis(ax, block)
    n = max(len(p["taus"]) for p in block["participants"])
    ax.set_xticks(list(range(1, n + 2)), [str(i) for i in range(1, n + 1)] + ["rec."])
    ax.set_xlabel("tuning trial")
    ax.set_ylabel("τ chosen")
    if len(block["participants"]) <= 12:
        ax.legend(fontsize=6, ncol=2, frameon=False, loc="best")
    files = _save(fig, out_dir, "fig_tuning_tau_by_trial")
    plt.close(fig)
    cap = ("The softness τ the optimiser chose for each tuning trial, one line per participant (the first trials "
           "are fixed space-filling points); star: the participant's recommended τ (posterior-mean optimum) used "
           f"in the comparison trials (n = {len(block['participants'])} participants).")
    return Figure("fig_tuning_tau_by_trial", files, cap + simulated)


def plot_posteriors(block: dict, out_dir: Path, *, simulated: str = "") -> Optional[Figure]:
    """The GP posterior of J after the last tuning trial, one panel per participant."""
    people = [p for p in block["participants"] if "grid" in p]
    if not people:
        return None
    plt = _plt()
    cols = min(4, len(people))
    rows = -(-len(people) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 1.9 * rows), squeeze=False)
    for ax, p in zip(axes.ravel(), people):
        g, m, s = (np.asarray(p[k]) for k in ("grid", "post_mean", "post_sd"))
        ax.fill_between(g, m - 2 * s, m + 2 * s, color=OKABE_ITO[5], alpha=0.3, lw=0)
        ax.plot(g, m, color=OKABE_ITO[0], lw=1)
        ax.plot(p["cost_taus"], p["costs"], "o", color="k", ms=2.5)
        r = (p["recommendation"] or {}).get("recommended_tau")
        if r is not None:
            ax.axvline(r, color=OKABE_ITO[3], lw=1, ls="--")
        if p["log_scale"]:
            ax.set_xscale("log")
        ax.set_title(p["participant"], fontsize=8)
        ax.set_xlabel("τ")
    for ax in axes.ravel()[len(people):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel("objective J")
    fig.tight_layout()
    files = _save(fig, out_dir, "fig_tuning_posterior")
    plt.close(fig)
    cap = ("Gaussian-process posterior of the objective J (cost, lower is better) after the last tuning trial, "
           "per participant: mean (line) ± 2 SD (band, including the fitted trial-to-trial noise), the tuning "
           "trials' J (dots) and the recommended τ "
           "(dashed). J uses the protocol's normalisation (docs/tuning.md).")
    return Figure("fig_tuning_posterior", files, cap + simulated)


def report_lines(block: dict) -> list[str]:
    """The "Adaptive tuning" section of report.md."""
    d = block["recommended_tau"]
    lines = ["## Adaptive tuning", ""]
    if d.get("n"):
        lines.append(f"Recommended τ over {d['n']} participants: median {d['median']:.3g} (quartiles {d['q1']:.3g} "
                     f"to {d['q3']:.3g}; range {d['min']:.3g} to {d['max']:.3g}; geometric mean "
                     f"{d['geometric_mean']:.3g}). The comparison trials (recommended τ against the comparison "
                     "mode) are the modes of the metric sections above; the tuning trials are not in them.")
    if block["n_without_recommendation"]:
        lines.append(f"{block['n_without_recommendation']} participant(s) have no recommendation stored yet.")
    lines += ["", "Figures: `fig_tuning_tau_by_trial.png`, `fig_tuning_posterior.png`.", "",
              "| participant | tuning trials | recommended τ | posterior SD of J | 95 % range of the optimum |",
              "|---|---|---|---|---|"]
    for p in block["participants"]:
        r = p["recommendation"] or {}
        rng = f"{r['tau_low']:.3g} to {r['tau_high']:.3g}" if "tau_low" in r else "-"
        tau = f"{r['recommended_tau']:.3g}" if "recommended_tau" in r else "-"
        sd = f"{r['posterior_sd']:.3g}" if "posterior_sd" in r else "-"
        lines.append(f"| {p['participant']} | {len(p['taus'])} | {tau} | {sd} | {rng} |")
    return lines + [""]
