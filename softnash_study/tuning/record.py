"""What a tuning trial and the recommendation store (:mod:`softnash_study.storage.tuning`
holds the layout): built here once, for sessions and for ``softnash simulate`` alike."""

from __future__ import annotations

import math
from typing import Mapping

from softnash_study.clock import now_iso
from softnash_study.config.tuning import OBJECTIVE_METRICS


def tuning_attrs(index: int, choice, row: Mapping[str, float]) -> dict:
    """The per-trial tuning record of TUNE trial ``index`` (1-based): the optimiser's
    :class:`~softnash_study.tuning.optimiser.Choice` and the metrics the objective uses
    (``row``: rms_mm, conflict_J, nfi of the trial; NaN for a trial that did not finish)."""
    out = {"tuning_index": int(index), "tuning_method": str(choice.method),
           "tuning_acquisition": float(choice.acquisition), "tuning_posterior_mean": float(choice.mean),
           "tuning_posterior_sd": float(choice.sd)}
    out.update({f"tuning_{m}": float(row.get(m, math.nan)) for m in OBJECTIVE_METRICS})
    return out


def recommendation_dict(rec, n_trials: int) -> dict:
    """``/tuning`` of a participant file from a :class:`~softnash_study.tuning.optimiser.Recommendation`."""
    return {"recommended_tau": rec.tau, "posterior_mean": rec.mean, "posterior_sd": rec.sd, "tau_low": rec.tau_low,
            "tau_high": rec.tau_high, "tuning_trials": int(n_trials), "computed": now_iso()}
