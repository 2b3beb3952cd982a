"""``softnash analyze``: the paper's statistics, a readable report and figures.

For each metric of :data:`METRICS` (see docs/metrics.md for the definitions):

* descriptives per mode: mean with a 95 % Student-t CI over the participants' cell
  means (a participant's mean over their trials of that mode), so that the unit of
  the interval is the independent unit, the participant;
* a one-way repeated-measures ANOVA over mode (:func:`softnash_study.analysis.stats.rm_anova`:
  F, df, p, Greenhouse-Geisser epsilon and corrected p) on the cell means of the
  participants with data in every mode that has data for the metric;
* a linear mixed model ``metric ~ C(mode, Treatment('CLASSIC')) + (1 | participant)``
  fitted by REML (statsmodels ``MixedLM``) on the trial-level values: each mode's
  coefficient against the reference, its SE, z, p and the Holm-adjusted p across
  those planned contrasts;
* Cronbach's alpha of the SoAS items after reversal: pooled over all trials, and
  the mean of the per-participant alphas.

A metric with no data (questionnaires of a simulated study) is skipped with a note;
a test the data cannot support (n < 2, singular fit) gets a note, not an error.

Writes ``stats.json``, ``report.md``, ``fig_<metric>_by_mode.png`` and
``fig_<metric>_vs_tau.png``.  pandas, statsmodels and matplotlib (the ``analysis``
extra) are imported inside the functions.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import warnings
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import numpy as np

from softnash_study import __version__
from softnash_study.analysis.export import StudyTable, _atomic_write_text, collect_inputs, load_study
from softnash_study.analysis.stats import cronbach_alpha, holm, mean_ci, reverse_items, rm_anova
from softnash_study.errors import InputError, SoftNashError

#: metrics analysed, in report order
METRICS = ("rms_mm", "conflict_J", "nfi", "balanced_score", "soas", "tlx")
LABELS = {
    "rms_mm": "RMS tracking error (mm)",
    "conflict_J": "Conflict energy (J)",
    "nfi": "Non-fighting index NFI (m/s)",
    "balanced_score": "BalancedScore (1)",
    "soas": "Sense of agency, SoAS score (1-7)",
    "tlx": "Workload, Raw NASA-TLX (0-100)",
}
BETTER = {"rms_mm": "lower", "conflict_J": "lower", "nfi": "lower", "balanced_score": "higher", "soas": "higher",
          "tlx": "lower"}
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


# --------------------------------------------------------------------------- per metric


def _anova_dict(res) -> dict:
    d = {"F": res.F, "df_num": res.df_num, "df_den": res.df_den, "p": res.p, "eps_gg": res.eps_gg, "p_gg": res.p_gg,
         "n_participants": res.n_subjects, "n_modes": res.n_conditions, "ss_mode": res.ss_conditions,
         "ss_participant": res.ss_subjects, "ss_error": res.ss_error, "ss_total": res.ss_total}
    if res.note:
        d["note"] = res.note
    return d


def _empty_anova(note: str) -> dict:
    return {"F": None, "df_num": None, "df_den": None, "p": None, "eps_gg": None, "p_gg": None, "n_participants": 0,
            "note": note}


def mixed_model(df, *, metric: str, modes: list[str], reference: str) -> dict:
    """REML fit of ``metric ~ C(mode, Treatment(reference)) + (1 | participant)`` on trial-level rows.

    Each non-reference mode gets ``coef`` (difference of its mean from the reference,
    in the metric's unit), ``se``, ``z = coef / se``, the two-sided normal ``p`` and
    ``p_holm`` (Holm over the contrasts of this metric).  Returns the contrasts in
    the order of ``modes`` and a ``note`` when the model cannot be fitted.
    """
    import statsmodels.formula.api as smf
    import pandas as pd

    out: dict[str, Any] = {"reference": reference, "contrasts": [], "formula":
                           f"{metric} ~ C(mode, Treatment('{reference}')) + (1 | participant)", "method": "REML"}
    d = df[["participant", "mode", metric]].dropna().rename(columns={metric: "y"})
    n_groups = d["participant"].nunique()
    out["n_obs"], out["n_participants"] = int(len(d)), int(n_groups)
    if reference not in modes:
        out["note"] = f"reference mode {reference} has no data for this metric; no contrasts"
        return out
    if len(modes) < 2:
        out["note"] = "only one mode has data; no contrasts"
        return out
    if n_groups < 2:
        out["note"] = f"too few participants for a mixed model ({n_groups}; need >= 2)"
        return out
    if not np.isfinite(d["y"].var()) or d["y"].var() == 0:
        out["note"] = "the metric does not vary; no mixed model"
        return out
    # Fit on y standardised to mean 0, SD 1 (the model is affine-equivariant: coefficients and SEs
    # scale back by the SD, z and p are unchanged); this keeps the optimiser well conditioned for
    # metrics of any unit (NFI ~ 1e-2, conflict ~ 1e-3 J).
    loc, sd = float(d["y"].mean()), float(d["y"].std(ddof=1))
    d = d.assign(mode=pd.Categorical(d["mode"], categories=modes), y=(d["y"] - loc) / sd)
    term = f"C(mode, Treatment({reference!r}))"
    caught: list[str] = []
    res = None
    errors = []
    for method in ("lbfgs", "powell", "nm"):
        try:
            with warnings.catch_warnings(record=True) as wlist:
                warnings.simplefilter("always")
                model = smf.mixedlm(f"y ~ {term}", d, groups=d["participant"])
                fit = model.fit(reml=True, method=method)
        except (np.linalg.LinAlgError, ValueError, ArithmeticError, IndexError) as exc:
            errors.append(f"{method}: {type(exc).__name__}: {' '.join(str(exc).split())}")
            continue
        res, caught = fit, sorted({" ".join(str(w.message).split()) for w in wlist})
        if getattr(fit, "converged", True):
            break
    if res is None:
        out["note"] = f"mixed model could not be fitted ({'; '.join(errors)})"
        return out
    out["optimizer"] = method
    others = [m for m in modes if m != reference]
    contrasts = []
    for m in others:
        name = f"{term}[T.{m}]"
        if name not in res.params.index:
            continue
        coef, se = float(res.params[name]) * sd, float(res.bse[name]) * sd
        z = coef / se if se > 0 else float("nan")
        contrasts.append({"mode": m, "coef": coef, "se": se, "z": z, "p": float(res.pvalues[name])})
    for c, ph in zip(contrasts, holm([c["p"] for c in contrasts])):
        c["p_holm"] = float(ph)
    out["contrasts"] = contrasts
    out["intercept"] = float(res.params["Intercept"]) * sd + loc
    out["participant_variance"] = float(np.asarray(res.cov_re)[0, 0]) * sd**2
    out["residual_variance"] = float(res.scale) * sd**2
    out["converged"] = bool(getattr(res, "converged", True))
    notes = []
    if not out["converged"]:
        notes.append("the optimiser did not report convergence")
    if any(not math.isfinite(c["se"]) for c in contrasts):
        notes.append("some standard errors are not finite (singular fit)")
    if caught:
        notes.append("statsmodels warned: " + "; ".join(caught))
    if notes:
        out["note"] = "; ".join(notes)
    return out


def metric_stats(df, *, metric: str, mode_order: list[str], reference: str, level: float = 0.95) -> dict:
    """Descriptives, RM-ANOVA and mixed model of one metric (see the module docstring)."""
    vals = df[["participant", "mode", metric]].dropna()
    if vals.empty:
        why = ("no questionnaire answers in the data (e.g. a simulated study)" if metric in ("soas", "tlx")
               else "no finite values")
        note = f"skipped: {why}"
        return {"skipped": True, "note": note, "anova": _empty_anova(note),
                "mixed": {"reference": reference, "contrasts": [], "note": note}, "descriptives": {}, "modes": []}
    modes = [m for m in mode_order if m in set(vals["mode"])]
    notes = []
    missing = [m for m in mode_order if m in set(df["mode"]) and m not in modes]
    if missing:
        notes.append(f"no finite values for mode(s) {', '.join(missing)}"
                     + (" (no assistive force, NFI undefined)" if metric == "nfi" else "") + "; left out")
    cell = vals.groupby(["participant", "mode"], observed=True)[metric].mean().unstack("mode").reindex(columns=modes)
    trials = vals.groupby("mode")[metric].size()
    desc = {}
    for m in modes:
        ci = mean_ci(cell[m].to_numpy(), level=level)
        desc[m] = {**ci.as_dict(), "n_participants": ci.n, "n_trials": int(trials.get(m, 0))}
        desc[m].pop("n")
    complete = cell.dropna()
    dropped = sorted(set(cell.index) - set(complete.index))
    if len(modes) < 2:
        anova = _empty_anova("only one mode has data; no ANOVA")
    else:
        anova = _anova_dict(rm_anova(complete.to_numpy()))
        if dropped:
            anova["excluded_participants"] = dropped
            anova["note"] = (anova.get("note", "") + "; " if anova.get("note") else "") + (
                f"{len(dropped)} participant(s) without data in every mode left out: {', '.join(dropped)}")
    anova["modes"] = modes
    mixed = mixed_model(vals, metric=metric, modes=modes, reference=reference)
    out = {"skipped": False, "modes": modes, "descriptives": desc, "anova": anova, "mixed": mixed,
           "n_trials": int(len(vals)), "n_participants": int(vals["participant"].nunique()),
           "cell_means": {p: {m: float(cell.loc[p, m]) for m in modes} for p in cell.index}}
    if notes:
        out["note"] = "; ".join(notes)
    return out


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


def analyze_table(table: StudyTable, *, reference: str = DEFAULT_REFERENCE, level: float = 0.95) -> dict:
    """All statistics of a study table as one JSON-ready dict (the content of ``stats.json``)."""
    require_analysis_extra()
    df = table_frame(table)
    notes = list(table.notes)
    modes_with_rows = [m for m in table.mode_order if m in set(df["mode"])]
    ref = reference
    if ref not in modes_with_rows:
        notes.append(f"reference mode {reference} is not in the data; mixed-model contrasts are not computed")
    metrics = {m: metric_stats(df, metric=m, mode_order=modes_with_rows, reference=ref, level=level) for m in METRICS}
    per_mode = []
    for m in modes_with_rows:
        sub = df[df["mode"] == m]
        per_mode.append({"mode": m, "kind": table.mode_kind.get(m, ""), "tau": table.mode_tau.get(m, float("nan")),
                         "n_trials": int(len(sub)), "n_participants": int(sub["participant"].nunique())})
    doc = {
        "generated_by": f"softnash-study {__version__}",
        "generated": _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds"),
        "data": {
            "files": table.files, "skipped": [{"path": s.path, "reason": s.reason} for s in table.skipped],
            "participants": table.participants, "n_participants": len(table.participants),
            "n_trials": len(table.rows), "include_incomplete": table.include_incomplete,
            "metrics_window": "fade windows excluded" if table.exclude_fades else "whole trial",
            "balanced_score_normalisation": table.normalisation_text(),
            "protocol_sha256": table.protocol_sha256, "data_software_versions": table.software_versions,
            "study": table.study_names, "modes": per_mode,
        },
        "mode_order": modes_with_rows,
        "reference": ref,
        "ci_level": level,
        "metrics": metrics,
        "reliability": {"soas": soas_reliability(df, table)},
        "notes": notes,
    }
    return _clean(doc)


# --------------------------------------------------------------------------- figures


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_by_mode(stats: dict, metric: str, path: Path) -> Optional[Path]:
    """Mean +- CI per mode, in the protocol's mode order, with each participant's mean as a grey dot."""
    ms = stats["metrics"][metric]
    if ms.get("skipped"):
        return None
    plt = _plt()
    modes = ms["modes"]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(modes) + 1.5), 3.6), dpi=110)
    xs = np.arange(len(modes))
    cells = ms.get("cell_means", {})
    for i, m in enumerate(modes):
        ys = [c[m] for c in cells.values() if c.get(m) is not None]
        jitter = np.random.default_rng(i).uniform(-0.12, 0.12, len(ys))  # fixed seed: reproducible figures
        ax.plot(i + jitter, ys, "o", color="0.75", ms=3, zorder=1)
    mean = np.array([_num(ms["descriptives"][m]["mean"]) for m in modes])
    lo = np.array([_num(ms["descriptives"][m]["lo"]) for m in modes])
    hi = np.array([_num(ms["descriptives"][m]["hi"]) for m in modes])
    err = np.vstack([np.where(np.isfinite(lo), mean - lo, 0), np.where(np.isfinite(hi), hi - mean, 0)])
    ax.errorbar(xs, mean, yerr=err, fmt="o", color="C0", capsize=4, lw=1.5, zorder=2)
    ax.set_xticks(xs, modes, rotation=30 if len(modes) > 4 else 0, ha="right" if len(modes) > 4 else "center")
    ax.set_ylabel(LABELS[metric])
    level = int(round(100 * stats.get("ci_level", 0.95)))
    ax.set_title(f"{LABELS[metric]}: mean +- {level}% CI ({BETTER[metric]} is better)", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_vs_tau(stats: dict, metric: str, path: Path, *, mode_kind: dict, mode_tau: dict) -> Optional[Path]:
    """Mean +- CI of the SoftNash modes against tau; CLASSIC and NONE (if present) as dashed reference lines."""
    ms = stats["metrics"][metric]
    if ms.get("skipped"):
        return None
    soft = [m for m in ms["modes"] if mode_kind.get(m) == "softnash" and math.isfinite(_num(mode_tau.get(m)))]
    if not soft:
        return None
    soft.sort(key=lambda m: float(mode_tau[m]))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=110)
    tau = np.array([float(mode_tau[m]) for m in soft])
    d = ms["descriptives"]
    mean = np.array([_num(d[m]["mean"]) for m in soft])
    lo = np.array([_num(d[m]["lo"]) for m in soft])
    hi = np.array([_num(d[m]["hi"]) for m in soft])
    err = np.vstack([np.where(np.isfinite(lo), mean - lo, 0), np.where(np.isfinite(hi), hi - mean, 0)])
    ax.errorbar(tau, mean, yerr=err, fmt="o-", color="C0", capsize=4, label="SoftNash modes")
    for i, m in enumerate(m for m in ms["modes"] if mode_kind.get(m) in ("classic", "none")):
        ax.axhline(_num(d[m]["mean"]), ls="--", color=f"C{i + 1}", lw=1, label=f"{m} (mean)")
    ax.set_xticks(tau, [f"{t:g}" for t in tau])
    if len(tau) == 1:
        ax.set_xlim(tau[0] - 1, tau[0] + 1)
    ax.set_xlabel("softness tau")
    ax.set_ylabel(LABELS[metric])
    level = int(round(100 * stats.get("ci_level", 0.95)))
    ax.set_title(f"{LABELS[metric]} against tau (mean +- {level}% CI)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _num(v) -> float:
    return float("nan") if v is None else float(v)


# --------------------------------------------------------------------------- report


def _f(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    v = float(v)
    if not math.isfinite(v):
        return "-"
    return f"{v:.{digits}g}" if abs(v) < 1e5 else f"{v:.3e}"


def _sent(text: str) -> str:
    """A note as one sentence ending in a single period."""
    return text.rstrip(" .") + "."


def _p(v) -> str:
    if v is None:
        return "-"
    return "< 0.001" if v < 0.001 else f"{v:.3f}"


def _p_eq(v) -> str:
    """``= 0.042`` or ``< 0.001`` (for 'p ...' in a sentence)."""
    s = _p(v)
    return s if s.startswith("<") or s == "-" else f"= {s}"


def format_report(stats: dict, figures: dict[str, list[str]]) -> str:
    """``report.md``: the data, the methods, one section per metric, reliability and notes."""
    d = stats["data"]
    lines = [f"# Analysis of {', '.join(d['study']) or 'a softnash study'}", "",
             f"Generated by {stats['generated_by']} on {stats['generated']}.", "", "## Data", "",
             f"- {len(d['files'])} participant file(s) read, {len(d['skipped'])} skipped.",
             f"- {d['n_participants']} participants ({', '.join(d['participants'])}), {d['n_trials']} trials "
             f"({'complete and incomplete' if d['include_incomplete'] else 'complete trials only'}).",
             f"- Metrics computed over the {d['metrics_window']}; {d['balanced_score_normalisation']}.",
             f"- Protocol sha256: {', '.join(d['protocol_sha256']) or 'unknown'}; data written by "
             f"{', '.join('softnash-study ' + v for v in d['data_software_versions']) or 'unknown software'}.", ""]
    if d["skipped"]:
        lines += ["Skipped:", ""] + [f"- `{s['path']}`: {s['reason']}" for s in d["skipped"]] + [""]
    lines += ["| mode | kind | tau | trials | participants |", "|---|---|---|---|---|"]
    for m in d["modes"]:
        lines.append(f"| {m['mode']} | {m['kind']} | {_f(m['tau'])} | {m['n_trials']} | {m['n_participants']} |")
    level = int(round(100 * stats["ci_level"]))
    lines += ["", "## Methods", "",
              f"Per metric: the mean and {level}% Student-t confidence interval per mode over the participants' "
              "cell means (each participant's mean over their trials of that mode); a one-way repeated-measures "
              "ANOVA over mode on those cell means for the participants with data in every mode (sums of squares; "
              "Greenhouse-Geisser epsilon and corrected p for departures from sphericity); and a linear mixed model "
              f"`metric ~ C(mode, Treatment('{stats['reference']}')) + (1 | participant)` fitted by REML on the "
              "trial-level values (statsmodels MixedLM), with Wald z tests of each mode against "
              f"{stats['reference']} and Holm-adjusted p across those contrasts. Definitions and assumptions: "
              "docs/metrics.md.", ""]
    for metric in METRICS:
        ms = stats["metrics"][metric]
        lines += [f"## {LABELS[metric]}", ""]
        if ms.get("skipped"):
            lines += [f"Not analysed: {_sent(ms['note'].removeprefix('skipped: '))}", ""]
            continue
        lines += [f"{BETTER[metric].capitalize()} is better. {ms['n_trials']} trials of {ms['n_participants']} "
                  "participants.", "", f"| mode | participants | trials | mean | {level}% CI |", "|---|---|---|---|---|"]
        for m in ms["modes"]:
            x = ms["descriptives"][m]
            lines.append(f"| {m} | {x['n_participants']} | {x['n_trials']} | {_f(x['mean'], 4)} | "
                         f"[{_f(x['lo'], 4)}, {_f(x['hi'], 4)}] |")
        a = ms["anova"]
        lines.append("")
        if a.get("F") is not None:
            lines.append(f"Repeated-measures ANOVA ({a['n_participants']} participants): F({_f(a['df_num'])}, "
                         f"{_f(a['df_den'])}) = {_f(a['F'], 4)}, p {_p_eq(a['p'])}; Greenhouse-Geisser epsilon = "
                         f"{_f(a['eps_gg'])}, corrected p {_p_eq(a['p_gg'])}.")
        else:
            lines.append("Repeated-measures ANOVA: not computed.")
        if a.get("note"):
            lines.append(f"Note: {_sent(a['note'])}")
        mx = ms["mixed"]
        lines.append("")
        if mx["contrasts"]:
            lines += [f"Mixed model ({mx['n_obs']} trials, {mx['n_participants']} participants), each mode minus "
                      f"{mx['reference']}:", "", "| mode | coef | SE | z | p | p (Holm) |", "|---|---|---|---|---|---|"]
            for c in mx["contrasts"]:
                lines.append(f"| {c['mode']} | {_f(c['coef'], 4)} | {_f(c['se'], 3)} | {_f(c['z'], 3)} | {_p(c['p'])} | "
                             f"{_p(c['p_holm'])} |")
        else:
            lines.append("Mixed model: no contrasts.")
        if mx.get("note"):
            lines += ["", f"Note: {_sent(mx['note'])}"]
        if ms.get("note"):
            lines += ["", f"Note: {_sent(ms['note'])}"]
        lines.append("")
        for fig in figures.get(metric, []):
            lines += [f"![{LABELS[metric]}]({fig})", ""]
    rel = stats["reliability"]["soas"]
    lines += ["## Reliability of the SoAS", ""]
    if rel.get("items"):
        lines.append(f"Cronbach's alpha of {len(rel['items'])} items ({len(rel['reversed'])} reverse-scored: "
                     f"{', '.join(rel['reversed']) or 'none'}), over {rel['n_trials']} trials: pooled alpha = "
                     f"{_f(rel['alpha_pooled'])}; mean of the per-participant alphas = "
                     f"{_f(rel['alpha_mean_of_participants'])} ({rel['n_participants_with_alpha']} participants).")
    if rel.get("note"):
        lines.append(f"Note: {_sent(rel['note'])}")
    lines.append("")
    if stats["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in stats["notes"]] + [""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- entry point


def analyze(data: Sequence[Path | str], *, out_dir: Path | str, include_incomplete: bool = False,
            exclude_fades: bool = False, reference: str = DEFAULT_REFERENCE, level: float = 0.95,
            force: bool = False) -> AnalysisResult:
    """Read the files, compute :func:`analyze_table` and write stats.json, report.md and the PNG figures to ``out_dir``.

    Raises
    ------
    MissingExtra
        pandas, statsmodels or matplotlib is not installed.
    InputError
        ``out_dir`` is a file, already holds an analysis (``stats.json`` or ``report.md``) and
        ``force`` is not set, or there is no trial to analyse.
    StorageError
        No input file could be read.
    """
    require_analysis_extra()
    inputs = collect_inputs(data)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a folder")
    if not force and out.is_dir() and any((out / name).exists() for name in ("stats.json", "report.md")):
        raise InputError(f"--out: {out} already holds an analysis; choose a new folder or --force to replace it")
    input_set = {f.resolve() for f in inputs}
    table = load_study(inputs, include_incomplete=include_incomplete, exclude_fades=exclude_fades)
    if not table.rows:
        raise InputError(f"nothing to analyse: no {'' if include_incomplete else 'complete '}trials in "
                         f"{len(table.files)} readable file(s)")
    stats = analyze_table(table, reference=reference, level=level)
    out.mkdir(parents=True, exist_ok=True)
    figures: list[Path] = []
    fig_names: dict[str, list[str]] = {}
    for metric in METRICS:
        for name, fn in ((f"fig_{metric}_by_mode.png", lambda p: plot_by_mode(stats, metric, p)),
                         (f"fig_{metric}_vs_tau.png", lambda p: plot_vs_tau(stats, metric, p, mode_kind=table.mode_kind,
                                                                          mode_tau=table.mode_tau))):
            path = out / name
            if path.resolve() in input_set:
                raise InputError(f"--out: {path} is an input data file; refusing to overwrite it")
            if fn(path) is not None:
                figures.append(path)
                fig_names.setdefault(metric, []).append(name)
    stats["figures"] = {k: v for k, v in fig_names.items()}
    stats_path, report_path = out / "stats.json", out / "report.md"
    for p in (stats_path, report_path):
        if p.resolve() in input_set:
            raise InputError(f"--out: {p} is an input data file; refusing to overwrite it")
    _atomic_write_text(stats_path, json.dumps(stats, indent=2, allow_nan=False) + "\n")
    _atomic_write_text(report_path, format_report(stats, fig_names))
    return AnalysisResult(out, stats_path, report_path, figures, stats, table.skipped)
