"""Names, units, scales and direction of the analysed metrics (one place for report and figures)."""

from __future__ import annotations

#: metrics analysed, in report order
METRICS = ("rms_mm", "conflict_J", "nfi", "balanced_score", "soas", "tlx")
#: axis label with unit
LABELS = {
    "rms_mm": "RMS tracking error (mm)",
    "conflict_J": "Conflict energy (J)",
    "nfi": "Non-fighting index NFI (m/s)",
    "balanced_score": "BalancedScore (dimensionless, 0-1)",
    "soas": "Sense of agency, SoAS score (1-7)",
    "tlx": "Workload, Raw NASA-TLX (0-100)",
}
#: short name for sentences
NAMES = {"rms_mm": "RMS tracking error", "conflict_J": "conflict energy", "nfi": "NFI",
         "balanced_score": "BalancedScore", "soas": "SoAS score", "tlx": "Raw TLX"}
BETTER = {"rms_mm": "lower", "conflict_J": "lower", "nfi": "lower", "balanced_score": "higher", "soas": "higher",
          "tlx": "lower"}
#: bounded scales: the axis shows the whole scale
SCALES = {"balanced_score": (0.0, 1.0), "soas": (1.0, 7.0), "tlx": (0.0, 100.0)}


def mode_sort_key(mode: str, kind: str, tau: float) -> tuple:
    """CLASSIC first, then the SoftNash modes by tau, then NONE, then anything else (by name)."""
    rank = {"classic": 0, "softnash": 1, "none": 2}.get(kind, 3)
    t = tau if rank == 1 and tau == tau else 0.0
    return (rank, t, mode)
