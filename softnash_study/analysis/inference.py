"""The statistics of one metric: descriptives, RM-ANOVA with sphericity, mixed model, paired tests.

:func:`metric_stats` takes the trial-level table (pandas, one row per trial with
``participant``, ``mode`` and the metric) and returns the ``metrics.<metric>`` block of
``stats.json`` (docs/metrics.md):

* **cell means**: a participant's mean over their trials of a mode;
* **descriptives** for every mode with data: mean, Student-t CI over participants and
  the Cousineau-Morey within-subject CI (:func:`within_subject_ci`; its half-width comes
  from the participants with every tested mode and is centred on the mode's mean);
* **structural values**: a mode whose value is fixed by construction (conflict energy and
  NFI of a mode without assistive force, :data:`STRUCTURAL`) stays in the descriptives
  but is left out of every test, with a note;
* **RM-ANOVA** on the participants with every tested mode (others listed), with Mauchly's
  test and the Greenhouse-Geisser and Huynh-Feldt corrections;
* **mixed model** (:mod:`softnash_study.analysis.models`) on all trials of the tested modes;
* **paired** t tests of each tested mode against the reference with Holm and dz;
* **lead**: which test the report leads with, and why (:func:`choose_lead`).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from scipy import stats as _st

from softnash_study.analysis.models import is_constant, mixed_model
from softnash_study.analysis.posthoc import corrected_p, paired_tests, sphericity
from softnash_study.analysis.stats import mean_ci, rm_anova

#: metric -> mode kinds whose value is fixed by construction (no assistive force: no conflict, NFI undefined)
STRUCTURAL = {"conflict_J": ("none",), "nfi": ("none",)}
#: Mauchly's p below which sphericity counts as violated
SPHERICITY_ALPHA = 0.05


def within_subject_ci(cells, *, level: float = 0.95) -> dict[str, tuple[float, float, int]]:
    """Cousineau-Morey within-subject CI of each mode from a complete participants x modes table.

    Each participant's values are centred on the grand mean, ``y'_ij = y_ij - m_i + m``
    (Cousineau 2005), and the Student-t half-width of mode ``j`` over the ``n`` participants
    is multiplied by ``sqrt(k / (k - 1))`` for the ``k`` modes (Morey 2008)::

        mean_j -+ t_{(1+level)/2, n-1} sd(y'_.j) / sqrt(n) * sqrt(k / (k - 1))

    Returns ``{mode: (lo, hi, n)}``; NaN bounds for ``n < 2`` or ``k < 2``.
    """
    x = cells.dropna()
    n, k = x.shape
    out = {}
    if n < 2 or k < 2:
        return {m: (math.nan, math.nan, n) for m in cells.columns}
    y = x.to_numpy(float)
    norm = y - y.mean(axis=1, keepdims=True) + y.mean()
    half = _st.t.ppf(0.5 + level / 2, n - 1) * norm.std(axis=0, ddof=1) / math.sqrt(n) * math.sqrt(k / (k - 1))
    for j, m in enumerate(x.columns):
        mu = float(y[:, j].mean())
        out[m] = (mu - float(half[j]), mu + float(half[j]), n)
    return out


def anova_block(complete, modes: list[str]) -> dict[str, Any]:
    """RM-ANOVA of a complete participants x modes table, with sphericity and the corrected p."""
    res = rm_anova(complete.to_numpy(float))
    sph = sphericity(complete.to_numpy(float)) if len(complete) else None
    a = {"F": res.F, "df_num": res.df_num, "df_den": res.df_den, "p": res.p, "n_participants": res.n_subjects,
         "n_modes": res.n_conditions, "ss_mode": res.ss_conditions, "ss_participant": res.ss_subjects,
         "ss_error": res.ss_error, "ss_total": res.ss_total, "modes": modes}
    notes = [res.note] if res.note else []
    if sph is not None:
        a.update(mauchly_W=sph.mauchly_W, mauchly_p=sph.mauchly_p, eps_gg=sph.eps_gg,
                 p_gg=corrected_p(res.F, res.df_num, res.df_den, sph.eps_gg), eps_hf=sph.eps_hf,
                 p_hf=corrected_p(res.F, res.df_num, res.df_den, sph.eps_hf))
        if sph.note and math.isfinite(res.F) and res.n_conditions > 2:  # two modes: spherical, nothing to say
            notes.append(sph.note)
    if notes:
        a["note"] = "; ".join(notes)
    return a


def choose_lead(anova: Mapping[str, Any], mixed: Mapping[str, Any]) -> dict[str, str]:
    """The omnibus p and the post hoc tests the report leads with, and why.

    The random-intercept model pools one error variance over modes (compound symmetry, which
    implies sphericity).  Sphericity holds (Mauchly p >= .05): lead with the mixed model's
    Satterthwaite t tests (they use every trial, also of participants missing a mode) and the
    uncorrected F.  Violated or untestable: lead with the paired t tests with Holm (each uses
    only its own two modes' variance) and a corrected F: Huynh-Feldt when eps_GG > .75, else
    Greenhouse-Geisser (Girden 1992).
    """
    mp, gg = anova.get("mauchly_p"), anova.get("eps_gg")
    has_mixed = bool(mixed.get("contrasts")) and all(
        c.get("df_satterthwaite") is not None and math.isfinite(c["df_satterthwaite"]) for c in mixed["contrasts"])
    if anova.get("n_modes") == 2:
        return {"omnibus": "p", "post_hoc": "mixed" if has_mixed else "paired",
                "reason": "with two modes sphericity holds trivially"}
    if mp is not None and math.isfinite(mp) and mp >= SPHERICITY_ALPHA:
        return {"omnibus": "p", "post_hoc": "mixed" if has_mixed else "paired",
                "reason": f"Mauchly's test does not reject sphericity (p = {mp:.3g})"}
    omni = "p_hf" if gg is not None and math.isfinite(gg) and gg > 0.75 else "p_gg"
    why = (f"Mauchly's test rejects sphericity (p = {mp:.3g})" if mp is not None and math.isfinite(mp)
           else "sphericity cannot be tested (too few participants with every mode)")
    return {"omnibus": omni, "post_hoc": "paired", "reason": why}


def _structural(metric: str, modes: list[str], mode_kind: Mapping[str, str]) -> list[str]:
    kinds = STRUCTURAL.get(metric, ())
    return [m for m in modes if mode_kind.get(m) in kinds]


def _descriptives(vals, cell, modes, tested, *, metric: str, level: float) -> dict:
    trials = vals.groupby("mode")[metric].size()
    ws = within_subject_ci(cell[tested], level=level) if len(tested) >= 2 else {}
    desc = {}
    for m in modes:
        ci = mean_ci(cell[m].to_numpy(), level=level)
        lo, hi, n_ws = ws.get(m, (math.nan, math.nan, 0))
        half = (hi - lo) / 2  # from the participants with every tested mode, centred on this mode's mean
        lo, hi = ci.mean - half, ci.mean + half
        desc[m] = {"mean": ci.mean, "sd": ci.sd, "se": ci.se, "lo": ci.lo, "hi": ci.hi, "level": level,
                   "ws_lo": lo, "ws_hi": hi, "ws_n_participants": n_ws, "n_participants": ci.n,
                   "n_trials": int(trials.get(m, 0))}
    return desc


def metric_stats(df, *, metric: str, mode_order: list[str], reference: str, mode_kind: Mapping[str, str],
                 level: float = 0.95) -> dict:
    """Descriptives, RM-ANOVA, mixed model and paired tests of one metric (module docstring)."""
    vals = df[["participant", "mode", metric]].dropna()
    if vals.empty:
        why = ("no questionnaire answers in the data (e.g. a simulated study)" if metric in ("soas", "tlx")
               else "no finite values")
        return {"skipped": True, "note": f"skipped: {why}", "modes": [], "descriptives": {}}
    modes = [m for m in mode_order if m in set(vals["mode"])]
    notes = []
    missing = [m for m in mode_order if m in set(df["mode"]) and m not in modes]
    if missing:
        notes.append(f"no finite values for mode(s) {', '.join(missing)}"
                     + (" (no assistive force, NFI undefined)" if metric == "nfi" else "") + "; left out")
    structural = _structural(metric, modes, mode_kind)
    if structural:
        notes.append(f"{', '.join(structural)} left out of the tests: its value is fixed by construction "
                     "(no assistive force); kept in the descriptives")
    tested = [m for m in modes if m not in structural]
    cell = vals.groupby(["participant", "mode"], observed=True)[metric].mean().unstack("mode").reindex(columns=modes)
    out: dict[str, Any] = {"skipped": False, "modes": modes, "tested_modes": tested,
                           "descriptives": _descriptives(vals, cell, modes, tested, metric=metric, level=level),
                           "n_trials": int(len(vals)), "n_participants": int(vals["participant"].nunique()),
                           "cell_means": {p: {m: float(cell.loc[p, m]) for m in modes} for p in cell.index}}
    tvals = vals[vals["mode"].isin(tested)]
    if is_constant(tvals[metric]):
        notes.append("the metric does not vary (range within 1e-9 of its magnitude, e.g. scripted answers); "
                     "no tests")
        out["constant"] = True
        out["note"] = "; ".join(notes)
        return out
    complete = cell[tested].dropna()
    dropped = sorted(set(cell.index) - set(complete.index))
    if len(tested) < 2:
        out["anova"] = {"F": None, "p": None, "n_participants": 0, "modes": tested,
                        "note": "only one mode to test; no ANOVA"}
    else:
        out["anova"] = anova_block(complete, tested)
        if dropped:
            out["anova"]["excluded_participants"] = dropped
            out["anova"]["note"] = "; ".join(filter(None, [out["anova"].get("note"), (
                f"{len(dropped)} participant(s) without data in every mode left out: {', '.join(dropped)}")]))
    out["mixed"] = mixed_model(tvals, metric=metric, modes=tested, reference=reference)
    if reference in tested:
        out["paired"] = paired_tests(cell[tested], tested, reference)
    out["lead"] = choose_lead(out["anova"], out["mixed"])
    if notes:
        out["note"] = "; ".join(notes)
    return out

