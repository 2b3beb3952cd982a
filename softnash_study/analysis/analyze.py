"""``softnash analyze``: the paper's statistics, a readable report and figures for a paper.

For each metric of :data:`METRICS` (definitions: docs/metrics.md), :func:`analyze_table`
collects :func:`softnash_study.analysis.inference.metric_stats` (descriptives with
between- and within-subject CIs, RM-ANOVA with Mauchly, GG and HF, the REML mixed model
with Wald z and Satterthwaite t tests, paired t tests, the test to lead with) and
Cronbach's alpha of the SoAS (:func:`soas_reliability`); :func:`analyze` writes
``stats.json``, ``report.md`` (:mod:`~softnash_study.analysis.report`), the figures as
PDF, SVG and PNG and their captions in ``figures.md``
(:mod:`~softnash_study.analysis.figures`).  A metric with no data (questionnaires of a
simulated study) is skipped with a note; a test the data cannot support gets a note,
not an error.  pandas, statsmodels and matplotlib (the ``analysis`` extra) are imported
inside the functions.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from softnash_study import __version__
from softnash_study.analysis.figures import INTERVALS, figures_markdown, plot_by_mode, plot_vs_tau
from softnash_study.analysis.inference import metric_stats
from softnash_study.analysis.metric_names import METRICS, mode_sort_key
from softnash_study.analysis.report import format_report
from softnash_study.analysis.stats import cronbach_alpha, reverse_items
from softnash_study.analysis.table import StudyTable, collect_inputs, load_study
from softnash_study.clock import now_iso
from softnash_study.errors import InputError, SoftNashError
from softnash_study.storage.atomic import atomic_write_text

__all__ = ["METRICS", "AnalysisResult", "MissingExtra", "analyze", "analyze_table", "soas_reliability"]
DEFAULT_REFERENCE = "CLASSIC"


class AnalysisResult(NamedTuple):
    out_dir: Path
    stats_path: Path
    report_path: Path
    figures: list[Path]
    stats: dict
    skipped: list  # softnash_study.analysis.export.Skipped


class MissingExtra(SoftNashError, ImportError):
    """The ``analysis`` extra (pandas, statsmodels, matplotlib) is not installed."""

    exit_code = 1


def require_analysis_extra() -> None:
    """Import pandas, statsmodels and matplotlib or raise :class:`MissingExtra` with the install command."""
    for mod in ("pandas", "statsmodels", "matplotlib"):
        try:
            __import__(mod)
        except ImportError as exc:
            raise MissingExtra(f"softnash analyze needs the 'analysis' extra ({mod} is missing: {exc}); "
                               "install it with: pip install 'softnash-study[analysis]'") from None


def _clean(obj):
    """JSON-safe copy: NaN/inf -> null, numpy scalars -> Python."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def table_frame(table: StudyTable):
    """The study table as a pandas DataFrame (one row per trial)."""
    import pandas as pd

    cols = ["participant", "trial", "mode", "kind", "tau", "complete", *METRICS,
            *[c for c in table.item_columns]]
    recs = [{c: r.get(c, np.nan) for c in cols} for r in table.rows]
    df = pd.DataFrame.from_records(recs, columns=cols)
    for c in [*METRICS, *table.item_columns, "tau"]:
        df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
    df["participant"] = df["participant"].astype(str)
    df["mode"] = df["mode"].astype(str)
    return df


# --------------------------------------------------------------------------- reliability


def soas_reliability(df, table: StudyTable, *, name: str = "soas") -> dict:
    """Cronbach's alpha of the ``name`` items after reversal: pooled over trials and mean of per-participant alphas."""
    items = [i for i in table.item_columns if table.item_owner.get(i) == name]
    if not items:
        return {"items": [], "note": f"no {name} item answers in the data", "alpha_pooled": None,
                "alpha_per_participant": {}, "alpha_mean_of_participants": None}
    x = df[["participant", *items]].dropna()
    rev = [table.item_reverse.get(i, False) for i in items]
    scales = {table.item_scale.get(i) for i in items if i in table.item_scale}
    lo, hi = scales.pop() if len(scales) == 1 else (0.0, 0.0)  # (0, 0): x -> -x, same alpha
    xr = reverse_items(x[items].to_numpy(float), rev, low=lo, high=hi)
    pooled = cronbach_alpha(xr)
    per = {}
    for pid, idx in x.groupby("participant").indices.items():
        per[str(pid)] = cronbach_alpha(xr[idx])
    finite = [a for a in per.values() if math.isfinite(a)]
    out = {"items": items, "reversed": [i for i, r in zip(items, rev) if r], "n_trials": int(len(x)),
           "alpha_pooled": pooled, "alpha_per_participant": per,
           "alpha_mean_of_participants": float(np.mean(finite)) if finite else float("nan"),
           "n_participants_with_alpha": len(finite)}
    notes = []
    if not math.isfinite(pooled):
        notes.append("pooled alpha undefined (fewer than 2 trials or no variance of the total)")
    if len(finite) < len(per):
        notes.append(f"{len(per) - len(finite)} participant(s) without a defined alpha (too few trials or "
                     "constant answers, e.g. scripted)")
    if notes:
        out["note"] = "; ".join(notes)
    return out


def ordered_modes(table: StudyTable, present: set[str]) -> list[str]:
    """The modes with rows, CLASSIC first, SoftNash by tau, NONE last (:func:`mode_sort_key`)."""
    modes = [m for m in table.mode_order if m in present]
    return sorted(modes, key=lambda m: mode_sort_key(m, table.mode_kind.get(m, ""),
                                                     float(table.mode_tau.get(m, float("nan")))))


def _data_block(table: StudyTable, df, modes: list[str]) -> dict:
    per_mode = []
    for m in modes:
        sub = df[df["mode"] == m]
        per_mode.append({"mode": m, "kind": table.mode_kind.get(m, ""), "tau": table.mode_tau.get(m, float("nan")),
                         "n_trials": int(len(sub)), "n_participants": int(sub["participant"].nunique())})
    return {
        "files": table.files, "skipped": [{"path": s.path, "reason": s.reason} for s in table.skipped],
        "exclusions": table.exclusions, "participants": table.participants,
        "n_participants": len(table.participants), "simulated_participants": table.simulated_participants,
        "scripted_answers": table.scripted_answers, "devices": sorted({str(r["device"]) for r in table.rows}),
        "n_trials": len(table.rows), "include_incomplete": table.include_incomplete,
        "metrics_window": "fade windows excluded" if table.exclude_fades else "whole trial",
        "balanced_score_normalisation": table.normalisation_text(), "protocol_sha256": table.protocol_sha256,
        "data_software_versions": table.software_versions, "study": table.study_names, "modes": per_mode,
    }


def analyze_table(table: StudyTable, *, reference: str = DEFAULT_REFERENCE, level: float = 0.95,
                  interval: str = "within") -> dict:
    """All statistics of a study table as one JSON-ready dict (the content of ``stats.json``)."""
    require_analysis_extra()
    df = table_frame(table)
    notes = list(table.notes)
    if table.adaptive:
        from softnash_study.config.tuning import TUNE_MODE

        n_tune = int((df["mode"] == TUNE_MODE).sum())
        df = df[df["mode"] != TUNE_MODE]
        notes.append(f"adaptive protocol: the {n_tune} tuning trials are left out of the mode statistics, which "
                     "compare the comparison trials (RECOMMENDED: each participant's recommended tau)")
    modes = ordered_modes(table, set(df["mode"]))
    if reference not in modes:
        notes.append(f"reference mode {reference} is not in the data; mixed-model contrasts are not computed")
    metrics = {m: metric_stats(df, metric=m, mode_order=modes, reference=reference, mode_kind=table.mode_kind,
                               level=level) for m in METRICS}
    doc = {
        "generated_by": f"softnash-study {__version__}",
        "generated": now_iso(timespec="seconds"),
        "data": _data_block(table, df, modes), "mode_order": modes, "reference": reference, "ci_level": level,
        "interval": interval, "metrics": metrics, "reliability": {"soas": soas_reliability(df, table)},
        "notes": notes,
    }
    return _clean(doc)


def _simulated_tag(stats: dict) -> str:
    sim = stats["data"]["simulated_participants"]
    if not sim:
        return ""
    n = stats["data"]["n_participants"]
    return " Simulated participants (softnash simulate), not people." if len(sim) == n else (
        f" {len(sim)} of the {n} participants are simulated (softnash simulate).")


def write_figures(stats: dict, table: StudyTable, out: Path, *, input_set: set[Path]) -> dict[str, list]:
    """All figures (PDF, SVG, PNG) into ``out``; returns ``{metric: [Figure]}``."""
    tag = _simulated_tag(stats)
    figs: dict[str, list] = {}
    kw = {"interval": stats["interval"], "level": stats["ci_level"], "simulated": tag}
    for metric in METRICS:
        for stem in (f"fig_{metric}_by_mode", f"fig_{metric}_vs_tau"):
            for ext in ("pdf", "svg", "png"):
                if (out / f"{stem}.{ext}").resolve() in input_set:
                    raise InputError(f"--out: {out / f'{stem}.{ext}'} is an input data file; refusing to overwrite it")
        ms = stats["metrics"][metric]
        made = [plot_by_mode(ms, metric, out, **kw),
                plot_vs_tau(ms, metric, out, mode_kind=table.mode_kind, mode_tau=table.mode_tau, **kw)]
        if any(made):
            figs[metric] = [f for f in made if f is not None]
    return figs


def _adaptive(stats: dict, table: StudyTable, out: Path, figs: dict, input_set: set[Path]) -> list[str]:
    """An adaptive study: stats["tuning"], the two tuning figures (into ``figs["tuning"]``); the report lines."""
    from softnash_study.analysis.adaptive import adaptive_block, plot_posteriors, plot_tau_by_trial, report_lines

    block = adaptive_block(table.files)
    if block is None:
        return []
    for stem in ("fig_tuning_tau_by_trial", "fig_tuning_posterior"):
        for ext in ("pdf", "svg", "png"):
            if (out / f"{stem}.{ext}").resolve() in input_set:
                raise InputError(f"--out: {out / f'{stem}.{ext}'} is an input data file; refusing to overwrite it")
    tag = _simulated_tag(stats)
    made = [plot_tau_by_trial(block, out, simulated=tag), plot_posteriors(block, out, simulated=tag)]
    figs["tuning"] = [f for f in made if f is not None]
    stats["tuning"] = _clean(block)
    return report_lines(block)


# --------------------------------------------------------------------------- entry point


def analyze(data: Sequence[Path | str], *, out_dir: Path | str, include_incomplete: bool = False,
            exclude_fades: bool = False, reference: str = DEFAULT_REFERENCE, level: float = 0.95,
            interval: str = "within", allow_mixed: bool = False, force: bool = False) -> AnalysisResult:
    """Read the files, compute :func:`analyze_table`, write stats.json, report.md, figures.md and the figures.

    ``interval`` is the kind of error bar in the figures: ``within`` (Cousineau-Morey, default)
    or ``between`` (Student-t over participants).

    Raises
    ------
    MissingExtra
        pandas, statsmodels or matplotlib is not installed.
    InputError
        ``out_dir`` is a file, already holds an analysis (``stats.json`` or ``report.md``) and
        ``force`` is not set, ``interval`` is unknown, files of different protocols without
        ``allow_mixed``, or there is no trial to analyse.
    StorageError
        No input file could be read.
    """
    require_analysis_extra()
    if interval not in INTERVALS:
        raise InputError(f"--interval: must be one of {', '.join(INTERVALS)}, got {interval!r}")
    inputs = collect_inputs(data)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a folder")
    if not force and out.is_dir() and any((out / name).exists() for name in ("stats.json", "report.md")):
        raise InputError(f"--out: {out} already holds an analysis; choose a new folder or --force to replace it")
    input_set = {f.resolve() for f in inputs}
    table = load_study(inputs, include_incomplete=include_incomplete, exclude_fades=exclude_fades,
                       allow_mixed=allow_mixed)
    if not table.rows:
        raise InputError(f"nothing to analyse: no {'' if include_incomplete else 'complete '}trials in "
                         f"{len(table.files)} readable file(s)")
    stats = analyze_table(table, reference=reference, level=level, interval=interval)
    paths = {name: out / name for name in ("stats.json", "report.md", "figures.md")}
    for p in paths.values():
        if p.resolve() in input_set:
            raise InputError(f"--out: {p} is an input data file; refusing to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    figs = write_figures(stats, table, out, input_set=input_set)
    extra_report = _adaptive(stats, table, out, figs, input_set) if table.adaptive else []
    stats["figures"] = {m: [n for f in fs for n in f.files] for m, fs in figs.items()}
    title = ", ".join(stats["data"]["study"]) or "a softnash study"
    atomic_write_text(paths["stats.json"], json.dumps(stats, indent=2, allow_nan=False) + "\n")
    atomic_write_text(paths["figures.md"], figures_markdown(figs, title=title))
    report = format_report(stats, {m: [f"{f.stem}.png" for f in fs] for m, fs in figs.items()})
    atomic_write_text(paths["report.md"], report + ("\n" + "\n".join(extra_report) if extra_report else ""))
    figure_paths = [out / n for names in stats["figures"].values() for n in names]
    return AnalysisResult(out, paths["stats.json"], paths["report.md"], figure_paths, stats, table.skipped)
