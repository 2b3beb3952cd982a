"""The planned analysis of one (simulated) study, and power over many studies.

For one study (its trials' metrics) :func:`study_tests` runs what ``softnash analyze``
runs, for the planned contrasts only:

* the one-way RM-ANOVA over mode on the participants' cell means of each metric
  (:func:`softnash_study.analysis.stats.rm_anova`; ``p`` and the Greenhouse-Geisser ``p_gg``);
* per contrast ``mode - reference``: the random-intercept mixed model's Wald z test and
  the paired t test on the cell means (:func:`softnash_study.analysis.posthoc.paired_tests`), each Holm-adjusted within its family
  (:func:`softnash_study.analysis.stats.holm`).  An equivalence contrast uses the two one-sided
  tests (TOST) against its margin.

Balanced complete data (every participant with the same number of finite trials in
every mode of the metric) use the closed forms of :mod:`softnash_study.analysis.balanced`;
anything else falls back to the REML fit of :func:`softnash_study.analysis.models.mixed_model`,
the ANOVA of the participants with every cell, and paired tests on the participants
with both cells.

Holm families: with a protocol ``analysis:`` block, all its contrasts form one family
(per test); without it, the contrasts of each metric form one family, as in
``softnash analyze``.

A contrast *succeeds* in a study when its Holm p is below alpha and, for a directional
contrast, the estimate has the expected sign (for a two-sided default contrast, either
sign).  Power is the share of studies in which it succeeds (:func:`power_table`), with a
Wilson 95 % interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from softnash_study.analysis.balanced import mixed_contrasts, tost_p, wilson_interval
from softnash_study.config.contrasts import CONTRAST_METRICS, Analysis
from softnash_study.analysis.metrics import balanced_scores
from softnash_study.analysis.stats import holm, rm_anova

DEFAULT_REFERENCE = "CLASSIC"


@dataclass(frozen=True)
class PlannedContrast:
    metric: str
    mode: str
    reference: str
    direction: Optional[str]  # lower | higher | None (two-sided)
    margin: Optional[float]  # equivalence margin (TOST) or None
    family: str  # Holm family

    @property
    def label(self) -> str:
        if self.margin is not None:
            return f"{self.metric}: |{self.mode} - {self.reference}| < {self.margin:g}"
        sign = {"lower": "<", "higher": ">", None: "vs"}[self.direction]
        return f"{self.metric}: {self.mode} {sign} {self.reference}"

    def as_dict(self) -> dict:
        return {"metric": self.metric, "mode": self.mode, "reference": self.reference, "direction": self.direction,
                "equivalence_margin": self.margin, "family": self.family, "label": self.label}


def planned_contrasts(protocol) -> list[PlannedContrast]:
    """The protocol's planned contrasts, or the default ones (every mode vs the reference, every metric)."""
    block: Optional[Analysis] = getattr(protocol, "analysis", None)
    if block is not None:
        return [PlannedContrast(c.metric, c.mode, c.reference, c.direction, c.equivalence_margin, "planned")
                for c in block.resolved()]
    names = protocol.mode_names
    kinds = {m.name: m.kind for m in protocol.modes}
    ref = DEFAULT_REFERENCE if DEFAULT_REFERENCE in names else names[0]
    out = []
    for metric in CONTRAST_METRICS:
        if metric == "nfi" and kinds[ref] == "none":
            continue
        for m in names:
            if m != ref and not (metric == "nfi" and kinds[m] == "none"):
                out.append(PlannedContrast(metric, m, ref, None, None, metric))
    return out


def _metric_table(trials: Sequence[dict], metric: str, modes: list[str], participants: list[str]):
    """``{(participant, mode): [values]}`` of the finite values, and the modes with any value."""
    cells: dict = {}
    for t in trials:
        v = t[metric]
        if v is not None and math.isfinite(v):
            cells.setdefault((t["participant"], t["mode"]), []).append(float(v))
    used = [m for m in modes if any((p, m) in cells for p in participants)]
    return cells, used


def _balanced_array(cells: dict, modes: list[str], participants: list[str]) -> Optional[np.ndarray]:
    counts = {len(cells.get((p, m), [])) for p in participants for m in modes}
    if len(counts) != 1 or 0 in counts or len(participants) < 2 or len(modes) < 2:
        return None
    return np.array([[cells[(p, m)] for m in modes] for p in participants])


def _paired(cell, modes: list[str], ref: str) -> dict:
    """``{mode: (se, df, p)}`` of the paired t tests against ``ref`` (:func:`softnash_study.analysis.posthoc.paired_tests`).

    ``se = mean_diff / t`` (NaN where the differences do not vary).
    """
    from softnash_study.analysis.posthoc import paired_tests

    out = {}
    for r in paired_tests(cell, modes, ref)["contrasts"]:
        se = abs(r["mean_diff"] / r["t"]) if math.isfinite(r["t"]) and r["t"] != 0 else math.nan
        out[r["mode"]] = (se, r["df"], r["p"])
    return out


def _tests_balanced(y: np.ndarray, modes: list[str], participants: list[str], pairs: list[tuple[str, str]]) -> dict:
    """``{(mode, ref): (d, se_mixed, df_mixed, p_mixed, se_paired, df_paired, p_paired)}``: closed-form mixed model."""
    import pandas as pd

    out = {}
    cell = pd.DataFrame(y.mean(axis=2), index=participants, columns=modes)
    for ref in dict.fromkeys(r for _, r in pairs):
        j_ref = modes.index(ref)
        others = [j for j in range(len(modes)) if j != j_ref]
        mx = mixed_contrasts(y, j_ref).contrasts
        pt = _paired(cell, modes, ref)
        for i, j in enumerate(others):
            if (modes[j], ref) in pairs:
                out[(modes[j], ref)] = (float(mx.estimate[i]), float(mx.se[i]), math.inf, float(mx.p[i]),
                                        *pt[modes[j]])
    return out


def _tests_fallback(trials: Sequence[dict], metric: str, modes: list[str], participants: list[str],
                    pairs: list[tuple[str, str]]) -> dict:
    """The same tests for unbalanced or incomplete data: the REML fit of ``softnash analyze``, paired tests."""
    import pandas as pd

    from softnash_study.analysis.models import mixed_model

    df = pd.DataFrame([{"participant": t["participant"], "mode": t["mode"], metric: t[metric]} for t in trials])
    df[metric] = pd.to_numeric(df[metric], errors="coerce").astype(float)
    vals = df.dropna()
    cell = vals.groupby(["participant", "mode"])[metric].mean().unstack("mode").reindex(columns=modes)
    num = lambda v: math.nan if v is None else float(v)  # noqa: E731
    out = {}
    for ref in dict.fromkeys(r for _, r in pairs):
        fit = {c["mode"]: c for c in mixed_model(vals, metric=metric, modes=modes, reference=ref).get("contrasts", [])}
        pt = _paired(cell, modes, ref)
        for mode, r in pairs:
            if r == ref:
                c = fit.get(mode, {})
                out[(mode, ref)] = (num(c.get("coef")), num(c.get("se")), math.inf, num(c.get("p")), *pt[mode])
    return out


def study_tests(trials: Sequence[dict], *, modes: list[str], contrasts: Sequence[PlannedContrast]) -> dict:
    """The planned tests of one study.

    ``trials``: dicts with ``participant, mode, complete, rms_mm, conflict_J, nfi`` (only
    complete trials are analysed, as ``softnash analyze`` does by default).  Returns
    ``{"anova": {metric: [p, p_gg]}, "contrasts": [[d, p_mixed, p_mixed_holm, p_paired,
    p_paired_holm], ...], "fallback": [metrics fitted with statsmodels]}`` with the
    contrasts in the given order (p: the TOST p for an equivalence contrast).
    """
    kept = [dict(t) for t in trials if t["complete"]]
    bs = balanced_scores([t["rms_mm"] for t in kept], [t["conflict_J"] for t in kept])
    for t, b in zip(kept, bs):
        t["balanced_score"] = float(b)
    participants = sorted({t["participant"] for t in kept})
    metrics = list(dict.fromkeys(c.metric for c in contrasts))
    anova, fallback, tests = {}, [], {}
    for metric in metrics:
        cells, used = _metric_table(kept, metric, modes, participants)
        pairs = [(c.mode, c.reference) for c in contrasts if c.metric == metric and c.mode in used and c.reference in used]
        y = _balanced_array(cells, used, participants)
        if y is not None:
            res = rm_anova(y.mean(axis=2))
            tests[metric] = _tests_balanced(y, used, participants, pairs)
        else:
            fallback.append(metric)
            complete = [p for p in participants if all((p, m) in cells for m in used)]
            res = rm_anova(np.array([[np.mean(cells[(p, m)]) for m in used] for p in complete]).reshape(len(complete),
                                                                                                     len(used)))
            tests[metric] = _tests_fallback(kept, metric, used, participants, pairs)
        anova[metric] = [_num(res.p), _num(res.p_gg)]
    rows = []
    for c in contrasts:
        d, se_m, df_m, p_m, se_p, df_p, p_p = tests[c.metric].get((c.mode, c.reference), (math.nan,) * 7)
        if c.margin is not None:
            p_m = float(tost_p(d, se_m, df_m, c.margin))
            p_p = float(tost_p(d, se_p, df_p, c.margin))
        rows.append([d, p_m, p_p])
    out_rows = [[r[0], r[1], math.nan, r[2], math.nan] for r in rows]
    for fam in dict.fromkeys(c.family for c in contrasts):
        idx = [i for i, c in enumerate(contrasts) if c.family == fam]
        hm = holm([rows[i][1] for i in idx])
        hp = holm([rows[i][2] for i in idx])
        for i, a, b in zip(idx, hm, hp):
            out_rows[i][2] = float(a)
            out_rows[i][4] = float(b)
    return {"anova": anova, "contrasts": [[_num(v) for v in r] for r in out_rows], "fallback": fallback,
            "n_complete_trials": len(kept), "n_trials": len(trials)}


def _num(v) -> Optional[float]:
    """JSON-safe float: NaN -> None."""
    v = float(v)
    return v if math.isfinite(v) else None


def success(contrast: PlannedContrast, row: list, alpha: float, *, test: str) -> bool:
    """Did the contrast succeed in this study (Holm p < alpha, in the expected direction)?"""
    d = row[0]
    p_holm = row[2] if test == "mixed" else row[4]
    if p_holm is None or d is None or not p_holm < alpha:
        return False
    if contrast.direction == "lower":
        return d < 0
    if contrast.direction == "higher":
        return d > 0
    return True


def power_table(studies_by_n: dict[int, list[dict]], contrasts: Sequence[PlannedContrast], alpha: float,
                metrics: Sequence[str]) -> dict:
    """Power of each contrast (both tests) and of each metric's RM-ANOVA, per sample size, with Wilson 95 % CIs."""
    out = {"contrasts": [], "anova": []}
    ns = sorted(studies_by_n)
    for j, c in enumerate(contrasts):
        entry = {**c.as_dict(), "by_n": []}
        for n in ns:
            st = studies_by_n[n]
            row = {"participants": n, "studies": len(st)}
            for test in ("mixed", "paired"):
                k = sum(success(c, s["contrasts"][j], alpha, test=test) for s in st)
                lo, hi = wilson_interval(k, len(st))
                row[test] = {"power": k / len(st) if st else None, "successes": k, "ci95": [lo, hi]}
            est = [s["contrasts"][j][0] for s in st if s["contrasts"][j][0] is not None]
            row["mean_estimate"] = float(np.mean(est)) if est else None
            entry["by_n"].append(row)
        out["contrasts"].append(entry)
    for metric in metrics:
        entry = {"metric": metric, "by_n": []}
        for n in ns:
            st = studies_by_n[n]
            k = sum(1 for s in st if s["anova"][metric][1] is not None and s["anova"][metric][1] < alpha)
            lo, hi = wilson_interval(k, len(st))
            entry["by_n"].append({"participants": n, "studies": len(st), "power": k / len(st) if st else None,
                                  "successes": k, "ci95": [lo, hi], "test": "Greenhouse-Geisser corrected p"})
        out["anova"].append(entry)
    return out
