"""``report.md`` of ``softnash analyze``: data, exclusions, methods, one section per metric, reliability."""

from __future__ import annotations

import math
from typing import Mapping

from softnash_study.analysis.metric_names import BETTER, LABELS, METRICS

OMNIBUS = {"p": "the uncorrected F test", "p_gg": "the Greenhouse-Geisser corrected F test",
           "p_hf": "the Huynh-Feldt corrected F test"}
POST_HOC = {"mixed": "the mixed model's Satterthwaite t tests (Holm)",
            "paired": "paired t tests against the reference (Holm)"}


def _f(v, digits: int = 3) -> str:
    if v is None or not math.isfinite(float(v)):
        return "-"
    v = float(v)
    return f"{v:.{digits}g}" if abs(v) < 1e5 else f"{v:.3e}"


def _p(v) -> str:
    if v is None or not math.isfinite(float(v)):
        return "-"
    return "< 0.001" if v < 0.001 else f"{v:.3f}"


def _p_eq(v) -> str:
    s = _p(v)
    return s if s.startswith("<") or s == "-" else f"= {s}"


def _sent(text: str) -> str:
    return text.rstrip(" .") + "."


def provenance_paragraph(d: Mapping) -> str:
    """The first paragraph: simulated participants and scripted answers are said first."""
    sim = d.get("simulated_participants", [])
    n = d["n_participants"]
    parts = []
    if sim:
        who = "All" if len(sim) == n else f"{len(sim)} of the"
        parts.append(f"**Simulated data.** {who} {n} participants ({', '.join(sim)}) were produced by the "
                     "simulator (`softnash simulate`), not by people; these results describe the simulated "
                     "participant model and support no conclusion about human users.")
    if d.get("scripted_answers"):
        parts.append("The questionnaire answers were scripted (`--answers`), not given by a person.")
    if not parts:
        parts.append(f"Data of {n} participants recorded on {', '.join(d.get('devices', [])) or 'the device'}.")
    return " ".join(parts)


def _data_section(stats: Mapping) -> list[str]:
    d = stats["data"]
    lines = ["## Data", "",
             f"- {len(d['files'])} participant file(s) read, {len(d['skipped'])} skipped.",
             f"- {d['n_participants']} participants ({', '.join(d['participants'])}), {d['n_trials']} trials "
             f"({'complete and incomplete' if d['include_incomplete'] else 'complete trials only'}).",
             f"- Metrics computed over the {d['metrics_window']}; {d['balanced_score_normalisation']}.",
             f"- Protocol sha256: {', '.join(d['protocol_sha256']) or 'unknown'}; data written by "
             f"{', '.join('softnash-study ' + v for v in d['data_software_versions']) or 'unknown software'}.", ""]
    if d["skipped"]:
        lines += ["Files or trials that could not be read:", ""]
        lines += [f"- `{s['path']}`: {s['reason']}" for s in d["skipped"]] + [""]
    lines += ["| mode | kind | tau | trials | participants |", "|---|---|---|---|---|"]
    for m in d["modes"]:
        lines.append(f"| {m['mode']} | {m['kind']} | {_f(m['tau'])} | {m['n_trials']} | {m['n_participants']} |")
    return lines + [""]


def _exclusions_section(stats: Mapping) -> list[str]:
    rows = stats["data"].get("exclusions", [])
    lines = ["## Exclusions", ""]
    if rows:
        lines += [f"{len(rows)} scheduled trial(s) are not analysed as run, or are replaced:", "",
                  "| participant | trial | mode | what | reason |", "|---|---|---|---|---|"]
        lines += [f"| {r['participant']} | {r['trial']} | {r['mode']} | {r['kind']} | {r['reason']} |" for r in rows]
    else:
        lines.append("Every scheduled trial was run once and completed.")
    dropped = [(m, stats["metrics"][m]["anova"]["excluded_participants"]) for m in METRICS
               if stats["metrics"][m].get("anova", {}).get("excluded_participants")]
    lines.append("")
    if dropped:
        lines += ["Participants left out of the repeated-measures ANOVA (a missing cell; they stay in the mixed "
                  "model and in the paired tests of the modes they have):", ""]
        lines += [f"- {LABELS[m]}: {', '.join(ps)}" for m, ps in dropped]
    else:
        lines.append("No participant was left out of a repeated-measures ANOVA.")
    return lines + [""]


def _methods(stats: Mapping) -> list[str]:
    level = int(round(100 * stats["ci_level"]))
    ref = stats["reference"]
    ci = ("Cousineau-Morey within-subject" if stats.get("interval", "within") == "within"
          else "between-subject Student-t")
    return ["## Methods", "",
            f"Per metric and mode: the mean of the participants' cell means (a participant's mean over their "
            f"trials of that mode), with a {level}% Student-t CI over participants and a {level}% Cousineau-Morey "
            f"within-subject CI; the figures show the {ci} intervals. Tests: a one-way repeated-measures ANOVA "
            "over mode on the cell means of the participants with every mode, with Mauchly's test of sphericity "
            "and the Greenhouse-Geisser and Huynh-Feldt corrections; a linear mixed model "
            f"`metric ~ C(mode, Treatment('{ref}')) + (1 | participant)` fitted by REML on the trials (every "
            "statsmodels optimiser tried, the highest REML log-likelihood kept), with Wald z and Satterthwaite t "
            f"tests of each mode against {ref}; and paired t tests of each mode's cell means against {ref} with "
            "Cohen's dz. Holm's adjustment runs over the contrasts of one metric in each family.",
            "",
            "Which test leads: the random-intercept model pools one error variance over all modes, which "
            "assumes sphericity. Where Mauchly's test does not reject it (p >= .05), the report leads with the "
            "uncorrected F and the mixed model's Satterthwaite t tests (they also use participants missing a "
            "mode). Where it rejects it or cannot be tested, the report leads with a corrected F (Huynh-Feldt if "
            "the Greenhouse-Geisser epsilon exceeds .75, else Greenhouse-Geisser) and the paired t tests, each "
            "of which uses only the variance of its own two modes. Modes whose value is fixed by construction "
            "(conflict energy and NFI without assistive force) are described but not tested. Definitions: "
            "docs/metrics.md.", ""]


def _anova_lines(a: Mapping) -> list[str]:
    if a.get("F") is None or not math.isfinite(float(a["F"])):
        return ["Repeated-measures ANOVA: not computed." + (f" {_sent(a['note'])}" if a.get("note") else "")]
    s = (f"Repeated-measures ANOVA ({a['n_participants']} participants, {a['n_modes']} modes): "
         f"F({_f(a['df_num'])}, {_f(a['df_den'])}) = {_f(a['F'], 4)}, p {_p_eq(a['p'])}. ")
    if a.get("mauchly_W") is not None:
        s += f"Mauchly's W = {_f(a['mauchly_W'])}, p {_p_eq(a['mauchly_p'])}. "
    s += (f"Greenhouse-Geisser epsilon = {_f(a.get('eps_gg'))}, p {_p_eq(a.get('p_gg'))}; Huynh-Feldt epsilon = "
          f"{_f(a.get('eps_hf'))}, p {_p_eq(a.get('p_hf'))}.")
    return [s] + ([f"Note: {_sent(a['note'])}"] if a.get("note") else [])


def _mixed_lines(mx: Mapping) -> list[str]:
    if not mx.get("contrasts"):
        return ["Mixed model: no contrasts." + (f" {_sent(mx['note'])}" if mx.get("note") else "")]
    lines = [f"Mixed model ({mx['n_obs']} trials, {mx['n_participants']} participants, optimiser "
             f"{mx.get('optimizer', '-')}), each mode minus {mx['reference']} (intercept = {_f(mx['intercept'], 4)}):",
             "", "| mode | estimate | SE | df | t | p | p (Holm) | p (z) | p (z, Holm) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in mx["contrasts"]:
        lines.append(f"| {c['mode']} | {_f(c['coef'], 4)} | {_f(c['se'])} | {_f(c['df_satterthwaite'])} | "
                     f"{_f(c['t'])} | {_p(c['p_satterthwaite'])} | {_p(c['p_satterthwaite_holm'])} | {_p(c['p'])} | "
                     f"{_p(c['p_holm'])} |")
    return lines + (["", f"Note: {_sent(mx['note'])}"] if mx.get("note") else [])


def _paired_lines(pt: Mapping) -> list[str]:
    lines = [f"Paired t tests against {pt['reference']}:", "",
             "| mode | n | mean difference | t | df | p | p (Holm) | dz |", "|---|---|---|---|---|---|---|---|"]
    for c in pt["contrasts"]:
        lines.append(f"| {c['mode']} | {c['n']} | {_f(c['mean_diff'], 4)} | {_f(c['t'])} | {_f(c['df'])} | "
                     f"{_p(c['p'])} | {_p(c['p_holm'])} | {_f(c['dz'])} |")
    return lines


def _metric_section(metric: str, ms: Mapping, figures: list[str], level: int) -> list[str]:
    lines = [f"## {LABELS[metric]}", ""]
    if ms.get("skipped"):
        return lines + [f"Not analysed: {_sent(ms['note'].removeprefix('skipped: '))}", ""]
    lines += [f"{BETTER[metric].capitalize()} is better. {ms['n_trials']} trials of {ms['n_participants']} "
              "participants.", "",
              f"| mode | participants | trials | mean | {level}% CI | {level}% within-subject CI |",
              "|---|---|---|---|---|---|"]
    for m in ms["modes"]:
        x = ms["descriptives"][m]
        lines.append(f"| {m} | {x['n_participants']} | {x['n_trials']} | {_f(x['mean'], 4)} | "
                     f"[{_f(x['lo'], 4)}, {_f(x['hi'], 4)}] | [{_f(x['ws_lo'], 4)}, {_f(x['ws_hi'], 4)}] |")
    lines.append("")
    if ms.get("note"):
        lines += [f"Note: {_sent(ms['note'])}", ""]
    if ms.get("constant"):
        return lines + [f"![{LABELS[metric]}]({f})" for f in figures] + [""]
    lead = ms["lead"]
    lines += [f"**Leading test:** {OMNIBUS[lead['omnibus']]} and {POST_HOC[lead['post_hoc']]}, because "
              f"{lead['reason']}.", ""]
    lines += _anova_lines(ms["anova"]) + [""]
    order = [_paired_lines(ms["paired"]) if "paired" in ms else [], _mixed_lines(ms["mixed"])]
    if lead["post_hoc"] == "mixed":
        order.reverse()
    for block in order:
        if block:
            lines += block + [""]
    for f in figures:
        lines += [f"![{LABELS[metric]}]({f})", ""]
    return lines


def _reliability(rel: Mapping) -> list[str]:
    lines = ["## Reliability of the SoAS", ""]
    if rel.get("items"):
        lines.append(f"Cronbach's alpha of {len(rel['items'])} items ({len(rel['reversed'])} reverse-scored: "
                     f"{', '.join(rel['reversed']) or 'none'}), over {rel['n_trials']} trials: pooled alpha = "
                     f"{_f(rel['alpha_pooled'])}; mean of the per-participant alphas = "
                     f"{_f(rel['alpha_mean_of_participants'])} ({rel['n_participants_with_alpha']} participants).")
    if rel.get("note"):
        lines.append(f"Note: {_sent(rel['note'])}")
    return lines + [""]


def format_report(stats: Mapping, figures: Mapping[str, list[str]]) -> str:
    """``report.md``: provenance first, then data, exclusions, methods, the metrics, reliability and notes."""
    d = stats["data"]
    lines = [f"# Analysis of {', '.join(d['study']) or 'a softnash study'}", "", provenance_paragraph(d), "",
             f"Generated by {stats['generated_by']} on {stats['generated']}. Figure captions: `figures.md`.", ""]
    lines += _data_section(stats) + _exclusions_section(stats) + _methods(stats)
    level = int(round(100 * stats["ci_level"]))
    for metric in METRICS:
        lines += _metric_section(metric, stats["metrics"][metric], figures.get(metric, []), level)
    lines += _reliability(stats["reliability"]["soas"])
    if stats["notes"]:
        lines += ["## Notes", ""] + [f"- {n}" for n in stats["notes"]] + [""]
    return "\n".join(lines)
