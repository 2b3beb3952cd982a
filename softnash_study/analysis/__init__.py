"""From participant files to results: per-trial metrics, the trial table and CSV export,
statistics, and the analysis report.

Modules: ``metrics`` (per-trial metrics), ``table`` and ``exclusions`` (the trial table
and the trials left out), ``export`` (CSV, sidecar), ``stats``, ``posthoc`` and
``models`` (RM-ANOVA, sphericity, paired tests, the REML mixed model), ``inference``
(one metric's statistics), ``figures``, ``report`` and ``analyze`` (the command).  Files
are read only through :mod:`softnash_study.storage`.
"""
