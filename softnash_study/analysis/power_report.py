"""Outputs of ``softnash power``: power.json, power.csv and the power curves (PDF, SVG, PNG) of both tests.

``power.json`` holds only what the studies determine (no clock time, no host), so the same
arguments give the same file on one laptop or on a cluster.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

from softnash_study import __version__
from softnash_study.analysis.planned import power_table
from softnash_study.storage.atomic import atomic_write_figure, atomic_write_text

METRIC_LABELS = {"rms_mm": "RMS error", "conflict_J": "conflict energy", "nfi": "NFI", "balanced_score": "BalancedScore"}
TEST_NAMES = {"mixed": "mixed model", "paired": "paired t"}
TESTS = {
    "mixed": "random-intercept mixed model (REML), Wald z test of mode - reference; TOST for equivalence",
    "paired": "paired t test on the participants' cell means; TOST for equivalence",
    "anova": "one-way repeated-measures ANOVA over mode, Greenhouse-Geisser corrected p",
}


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def power_document(loaded, by_n: dict, contrasts, *, alpha: float, seed: int, studies: int) -> dict:
    metrics = list(dict.fromkeys(c.metric for c in contrasts))
    table = power_table(by_n, contrasts, alpha, metrics)
    fallback = {str(n): sum(1 for s in st if s["fallback"]) for n, st in by_n.items()}
    return _clean({
        "generated_by": f"softnash-study {__version__}",
        "protocol": {"study": loaded.protocol.study.name, "sha256": loaded.sha256},
        "participants": sorted(by_n), "studies": studies, "seed": seed, "alpha": alpha,
        "planned": getattr(loaded.protocol, "analysis", None) is not None,
        "holm_families": "all planned contrasts" if getattr(loaded.protocol, "analysis", None) is not None
        else "the contrasts of each metric",
        "success": "Holm-adjusted p < alpha and, for a directional contrast, the estimate in the expected direction",
        "interval": "Wilson 95 % score interval",
        "tests": TESTS,
        "simulation": "metrics-only fast path: the servo step, safety layer, simulated participant and metrics of "
                      "softnash simulate, without sample files; no questionnaires",
        "studies_with_statsmodels_fallback": fallback,
        **table,
    })


def power_csv(doc: dict) -> str:
    """One row per contrast, test and sample size (plus the ANOVA rows)."""
    buf = io.StringIO()
    buf.write("metric,mode,reference,hypothesis,test,participants,studies,power,ci95_low,ci95_high,mean_estimate\n")
    f = lambda v: "" if v is None else f"{v:.6g}"  # noqa: E731
    for c in doc["contrasts"]:
        hyp = (f"equivalence within {c['equivalence_margin']:g}" if c["equivalence_margin"] is not None
               else c["direction"] or "two-sided")
        for row in c["by_n"]:
            for test in ("mixed", "paired"):
                r = row[test]
                buf.write(f"{c['metric']},{c['mode']},{c['reference']},{hyp},{test},{row['participants']},"
                          f"{row['studies']},{f(r['power'])},{f(r['ci95'][0])},{f(r['ci95'][1])},"
                          f"{f(row['mean_estimate'])}\n")
    for a in doc["anova"]:
        for row in a["by_n"]:
            buf.write(f"{a['metric']},,,any difference between modes,anova,{row['participants']},{row['studies']},"
                      f"{f(row['power'])},{f(row['ci95'][0])},{f(row['ci95'][1])},\n")
    return buf.getvalue()


def plot_power(doc: dict, stem: Path, *, test: str = "mixed") -> list[Path]:
    """Power against n, one panel per metric, one line per contrast (Wilson 95 % bars); 80 % and 90 % marked."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    metrics = list(dict.fromkeys(c["metric"] for c in doc["contrasts"]))
    cols = min(2, len(metrics))
    rows = -(-len(metrics) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False, sharex=True)
    colors = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000"]
    # one colour per contrast label in every panel, and one legend for all of them
    labels = list(dict.fromkeys(c["label"].split(": ", 1)[1] for c in doc["contrasts"]))
    for ax, metric in zip(axes.flat, metrics):
        cs = [c for c in doc["contrasts"] if c["metric"] == metric]
        for c in cs:
            i = labels.index(c["label"].split(": ", 1)[1])
            ns = [r["participants"] for r in c["by_n"]]
            pw = [r[test]["power"] for r in c["by_n"]]
            lo = [r[test]["power"] - r[test]["ci95"][0] for r in c["by_n"]]
            hi = [r[test]["ci95"][1] - r[test]["power"] for r in c["by_n"]]
            lab = c["label"].split(": ", 1)[1]
            ax.errorbar(ns, pw, yerr=[lo, hi], marker="o", ms=4, capsize=3, lw=1.4, color=colors[i % len(colors)],
                        ls="-" if i < len(colors) else "--", label=lab)
        for level, style in ((0.8, "--"), (0.9, ":")):
            ax.axhline(level, color="0.35", ls=style, lw=1)
            ax.text(1.0, level, f" {int(level * 100)} %", transform=ax.get_yaxis_transform(), va="center",
                    fontsize=8, color="0.35")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xticks(doc["participants"])
        ax.set_title(METRIC_LABELS.get(metric, metric), fontsize=10)
        ax.set_ylabel(f"power ({TEST_NAMES[test]})")
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("participants")
    # the legend below the panels, off the curves
    handles = {}
    for ax in axes.flat[:len(metrics)]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    ncol = min(4, len(labels))
    fig.tight_layout(rect=(0, (0.035 * -(-len(labels) // ncol) + 0.02) * 2 / rows, 1, 1))
    fig.legend([handles[lab] for lab in labels], labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
    paths = []
    for ext in ("pdf", "svg", "png"):
        path = stem.with_suffix(f".{ext}")
        atomic_write_figure(fig, path, dpi=200 if ext == "png" else None,
                            metadata={"Date": None} if ext in ("pdf", "svg") else None)
        paths.append(path)
    plt.close(fig)
    return paths


def write_outputs(out: Path, loaded, by_n: dict, contrasts, *, alpha: float, seed: int, studies: int):
    """Write power.json, power.csv, power.{pdf,svg,png} (mixed model) and power_paired.{pdf,svg,png} into ``out``.

    Returns (document, files).
    """

    doc = power_document(loaded, by_n, contrasts, alpha=alpha, seed=seed, studies=studies)
    files = [out / "power.json", out / "power.csv"]
    atomic_write_text(files[0], json.dumps(doc, indent=2, allow_nan=False) + "\n")
    atomic_write_text(files[1], power_csv(doc))
    try:
        files += plot_power(doc, out / "power", test="mixed")
        files += plot_power(doc, out / "power_paired", test="paired")
    except ImportError:
        pass  # matplotlib (the analysis extra) missing: the numbers are written, the figure is not
    return doc, files

