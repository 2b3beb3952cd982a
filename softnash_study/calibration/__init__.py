"""``softnash calibrate``: fit free protocol values to observed per-mode results.

Modules: :mod:`.targets` (the TABLE of per-mode targets), :mod:`.spec` (the free
values, their paths and bounds), :mod:`.edit` (writing fitted values into the
protocol text, comments kept), :mod:`.fit` (the loss over common random numbers
and the bounded optimiser), :mod:`.report` (fit table, held-out predictions,
sensitivity and the figure).  See docs/calibration.md.
"""
