"""From participant files to results: per-trial metrics, the trial table and CSV export,
statistics, and the analysis report.

Modules: ``metrics``, ``export``, ``stats``, ``analyze``.  Files are read only through
:mod:`softnash_study.storage`.
"""
