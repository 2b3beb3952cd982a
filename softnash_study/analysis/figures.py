"""Figures of ``softnash analyze``, ready for a paper, and their captions.

Each figure is written as vector PDF and SVG and as a 300 dpi PNG, without a title
(the caption goes to ``figures.md``).  Intervals are Cousineau-Morey within-subject
95 % CIs by default (``interval="between"``: Student-t CIs over participants); the
caption names the kind of interval and the n it rests on.  Modes run CLASSIC,
NASH_tau by tau, NONE; questionnaire axes span their scale; colours are the
Okabe-Ito colour-blind-safe palette.  matplotlib is imported inside the functions.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, NamedTuple, Optional

import numpy as np

from softnash_study.analysis.metric_names import BETTER, LABELS, NAMES, SCALES
from softnash_study.storage.atomic import atomic_write_figure

#: Okabe & Ito (2008) colour-blind-safe palette
OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#D55E00", "#CC79A7", "#56B4E9", "#F0E442", "#000000")
FORMATS = ("pdf", "svg", "png")
DPI = 300
INTERVALS = ("within", "between")


class Figure(NamedTuple):
    stem: str  #: file name without suffix
    files: list[str]  #: the written file names (PDF, SVG, PNG)
    caption: str


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.spines.top": False, "axes.spines.right": False,
                         "svg.fonttype": "none", "pdf.fonttype": 42})
    return plt


def _save(fig, out_dir: Path, stem: str) -> list[str]:
    names = []
    for ext in FORMATS:
        path = out_dir / f"{stem}.{ext}"
        atomic_write_figure(fig, path, dpi=DPI, bbox_inches="tight",
                            metadata={"Date": None} if ext in ("svg", "pdf") else None)
        names.append(path.name)
    return names


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def _interval(d: Mapping, interval: str) -> tuple[float, float]:
    lo, hi = ("ws_lo", "ws_hi") if interval == "within" else ("lo", "hi")
    return _num(d.get(lo)), _num(d.get(hi))


def _yerr(mean: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    ok = np.isfinite(lo) & np.isfinite(hi)
    return np.vstack([np.where(ok, mean - lo, 0.0), np.where(ok, hi - mean, 0.0)])


def _bound_axis(ax, metric: str) -> None:
    if metric in SCALES:
        lo, hi = SCALES[metric]
        pad = 0.03 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)


def interval_text(ms: Mapping, interval: str, level: float) -> str:
    """The kind of interval and its n, for a caption."""
    pct = f"{100 * level:g} %"
    if interval == "within":
        ns = {d.get("ws_n_participants") for d in ms["descriptives"].values() if d.get("ws_n_participants")}
        n = max(ns) if ns else 0
        return (f"error bars: Cousineau-Morey within-subject {pct} CIs over the {n} participants with every "
                f"tested mode")
    return f"error bars: Student-t {pct} CIs over participants (between-subject)"


def plot_by_mode(ms: Mapping, metric: str, out_dir: Path, *, interval: str = "within", level: float = 0.95,
                 simulated: str = "") -> Optional[Figure]:
    """Mean and CI per mode (in the given mode order) with each participant's cell mean as a grey dot."""
    if ms.get("skipped"):
        return None
    plt = _plt()
    modes = list(ms["modes"])
    desc = ms["descriptives"]
    fig, ax = plt.subplots(figsize=(max(3.3, 0.55 * len(modes) + 1.2), 2.8))
    xs = np.arange(len(modes))
    for i, m in enumerate(modes):
        ys = [c[m] for c in ms.get("cell_means", {}).values() if c.get(m) is not None]
        jitter = np.random.default_rng(i).uniform(-0.15, 0.15, len(ys))  # fixed seed: reproducible figures
        ax.plot(i + jitter, ys, "o", color="0.72", ms=2.5, zorder=1, lw=0)
    mean = np.array([_num(desc[m]["mean"]) for m in modes])
    lo, hi = (np.array(v) for v in zip(*(_interval(desc[m], interval) for m in modes)))
    ax.errorbar(xs, mean, yerr=_yerr(mean, lo, hi), fmt="o", color=OKABE_ITO[0], ms=4.5, capsize=3, lw=1.2,
                zorder=2)
    ax.set_xticks(xs, modes, rotation=35 if len(modes) > 4 else 0, ha="right" if len(modes) > 4 else "center")
    ax.set_xlabel("Assistance mode")
    ax.set_ylabel(LABELS[metric])
    _bound_axis(ax, metric)
    ax.grid(axis="y", alpha=0.3, lw=0.5)
    stem = f"fig_{metric}_by_mode"
    files = _save(fig, out_dir, stem)
    plt.close(fig)
    untested = [m for m in modes if m not in ms.get("tested_modes", modes)]
    n_all = ms.get("n_participants", 0)
    cap = (f"{LABELS[metric]} per assistance mode ({BETTER[metric]} is better): mean of the participants' cell "
           f"means (blue), {interval_text(ms, interval, level)}; grey dots: each participant's cell mean "
           f"(n = {n_all} participants, {ms.get('n_trials', 0)} trials).")
    if untested and interval == "within":
        cap += f" {', '.join(untested)}: value fixed by construction, no interval and no test."
    return Figure(stem, files, cap + _constant_note(ms) + simulated)


def _constant_note(ms: Mapping) -> str:
    return " The values do not vary (e.g. scripted answers): no test." if ms.get("constant") else ""


def plot_vs_tau(ms: Mapping, metric: str, out_dir: Path, *, mode_kind: Mapping[str, str],
                mode_tau: Mapping[str, float], interval: str = "within", level: float = 0.95,
                simulated: str = "") -> Optional[Figure]:
    """The SoftNash modes against tau on a numeric axis; CLASSIC and NONE means as horizontal lines."""
    if ms.get("skipped"):
        return None
    soft = [m for m in ms["modes"] if mode_kind.get(m) == "softnash" and math.isfinite(_num(mode_tau.get(m)))]
    if not soft:
        return None
    soft.sort(key=lambda m: float(mode_tau[m]))
    plt = _plt()
    d = ms["descriptives"]
    fig, ax = plt.subplots(figsize=(3.6, 2.8))
    tau = np.array([float(mode_tau[m]) for m in soft])
    mean = np.array([_num(d[m]["mean"]) for m in soft])
    lo, hi = (np.array(v) for v in zip(*(_interval(d[m], interval) for m in soft)))
    ax.errorbar(tau, mean, yerr=_yerr(mean, lo, hi), fmt="o-", color=OKABE_ITO[0], ms=4, capsize=3, lw=1.2,
                label="Soft-Nash")
    refs = [m for m in ms["modes"] if mode_kind.get(m) in ("classic", "none")]
    styles = {"classic": (OKABE_ITO[1], "--"), "none": (OKABE_ITO[3], ":")}
    for m in refs:
        colour, ls = styles[mode_kind[m]]
        ax.axhline(_num(d[m]["mean"]), ls=ls, color=colour, lw=1.2, label=m)
    ax.set_xlim(min(tau.min(), 0.0) - 0.4, tau.max() + 0.4)
    ticks = sorted({0.0, *tau.tolist()})  # the axis starts at tau = 0 (hard Nash): proportional spacing
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.set_xlabel("Softness τ (dimensionless)")
    ax.set_ylabel(LABELS[metric])
    _bound_axis(ax, metric)
    ax.grid(alpha=0.3, lw=0.5)
    ax.legend(fontsize=7, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=len(refs) + 1)
    stem = f"fig_{metric}_vs_tau"
    files = _save(fig, out_dir, stem)
    plt.close(fig)
    cap = (f"{LABELS[metric]} of the Soft-Nash modes against the softness τ ({BETTER[metric]} is better): mean "
           f"of the participants' cell means, {interval_text(ms, interval, level)}; horizontal lines: mean of "
           f"{' and '.join(refs) or 'no reference mode'} (n = {ms.get('n_participants', 0)} participants).")
    return Figure(stem, files, cap + _constant_note(ms) + simulated)


def figures_markdown(figs: Mapping[str, list[Figure]], *, title: str) -> str:
    """``figures.md``: one caption per figure, with the files it was written to."""
    lines = [f"# Figures: {title}", ""]
    for metric, items in figs.items():
        for f in items:
            lines += [f"## {f.stem}", "", f"![{NAMES.get(metric, metric)}]({f.stem}.png)", "",
                      f"Files: {', '.join(f'`{x}`' for x in f.files)}.", "", f.caption, ""]
    return "\n".join(lines)
