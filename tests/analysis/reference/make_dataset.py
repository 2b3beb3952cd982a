"""Write tests/analysis/data/reference_trials.csv: the fixed dataset of the R reference tests.

11 participants x the paper's 8 modes, one trial per mode, with the awkward cases a
real study has (run once; the CSV is committed and must not change without
regenerating the R references with make_reference.R):

* P04 has no NASH_5 trial (a missing cell in every metric);
* P09's TLX after NONE is missing (a missing cell in one metric only);
* P02 repeated NASH_2 (two trials: the cell mean is their mean, the mixed model uses both);
* conflict energy is exactly 0 and NFI empty for NONE (structural, no assistive force);
* SoAS is scripted-constant up to float rounding (variance ~1e-31);
* the residual spread grows with the mode's softness (sphericity is violated).

Run: python tests/analysis/reference/make_dataset.py
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE.parent / "data" / "reference_trials.csv"
MODES = ["CLASSIC", "NASH_0", "NASH_1", "NASH_2", "NASH_3", "NASH_5", "NASH_8", "NONE"]
TAU = {"NASH_0": 0, "NASH_1": 1, "NASH_2": 2, "NASH_3": 3, "NASH_5": 5, "NASH_8": 8}
RMS = dict(zip(MODES, [4.4, 5.1, 4.4, 4.7, 5.4, 5.6, 6.4, 14.3]))  # mm
RMS_SD = dict(zip(MODES, [0.3, 0.4, 0.4, 0.5, 0.6, 0.8, 1.0, 3.0]))
CONFLICT = dict(zip(MODES, [0.56, 0.77, 0.28, 0.21, 0.21, 0.15, 0.11, 0.0]))  # J
TLX = dict(zip(MODES, [55, 60, 45, 40, 42, 45, 50, 70]))


def main() -> None:
    rng = np.random.default_rng(20261216)
    rows = []
    for i in range(11):
        pid = f"P{i + 1:02d}"
        b_rms, b_conf, b_tlx = rng.normal(0, 0.8), rng.normal(0, 0.06), rng.normal(0, 8)
        order = [MODES[(i + j) % 8] for j in range(8)]
        if pid == "P02":
            order.insert(order.index("NASH_2") + 1, "NASH_2")
        if pid == "P04":
            order.remove("NASH_5")
        for t, m in enumerate(order, start=1):
            rms = RMS[m] + b_rms + rng.normal(0, RMS_SD[m])
            conf = 0.0 if m == "NONE" else max(0.02, CONFLICT[m] + b_conf + rng.normal(0, 0.04 + 0.1 * CONFLICT[m]))
            assist = 0.0 if m == "NONE" else float(rng.uniform(30, 60))
            tlx = float(np.clip(5 * round((TLX[m] + b_tlx + rng.normal(0, 6)) / 5), 0, 100))
            soas = 4.0 + (1e-15 if (i + t) % 3 == 0 else 0.0)  # scripted answers: constant up to rounding
            rows.append({"participant": pid, "trial": t, "mode": m, "tau": TAU.get(m, ""), "complete": "true",
                         "rms_mm": rms, "conflict_J": conf, "assist_Ns": assist,
                         "nfi": conf / assist if assist > 0 else "", "soas": soas,
                         "tlx": "" if (pid == "P09" and m == "NONE") else tlx})
    r = np.array([x["rms_mm"] for x in rows])
    c = np.array([x["conflict_J"] for x in rows])
    bs = 0.5 * (1 - (r - r.min()) / np.ptp(r)) + 0.5 * (1 - (c - c.min()) / np.ptp(c))
    cols = ["participant", "trial", "mode", "tau", "complete", "rms_mm", "conflict_J", "assist_Ns", "nfi",
            "balanced_score", "soas", "tlx"]
    with open(OUT, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        for x, b in zip(rows, bs):
            x["balanced_score"] = float(b)
            w.writerow([repr(x[k]) if isinstance(x[k], float) else x[k] for k in cols])


if __name__ == "__main__":
    main()
