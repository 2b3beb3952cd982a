"""Objective metrics of one tracking trial (paper, "Objective Metrics").

Symbols follow the paper: stylus position ``p``, target ``q``, error ``e = p - q``,
stylus velocity ``v = p'`` and the assistive force ``F_a`` actually sent to the
device (the ``force`` sample field, after clipping, fades and the watchdog).

Discretisation
--------------
The servo holds each force for one sample period ``dt`` (zero-order hold), so sample
``k`` stands for the interval ``[t_k, t_k + dt)`` and every time integral is the
rectangle (left Riemann) sum over the samples kept::

    int_0^T g(t) dt  ~=  sum_k g_k dt,        T = N dt

with ``N`` the number of samples kept.  With this rule the RMS is exactly the root of
the mean of ``||e_k||^2`` over the kept samples, whatever ``dt`` is.

Which samples are kept
----------------------
All of them by default (the whole trial, as in the paper).  With
``exclude_fades=True`` the samples flagged :data:`~softnash_study.records.FLAG_FADING`
(inside the fade-in/fade-out windows) are dropped, and ``T`` shrinks accordingly.
Samples with a non-finite value in any field a metric uses (possible only in an
aborted trial) are always dropped and counted in ``n_nonfinite``.

BalancedScore is not a per-trial metric: it min-max normalises over a *set* of
trials, see :func:`balanced_scores`.
"""

from __future__ import annotations

from typing import Mapping, NamedTuple

import numpy as np

from softnash_study.errors import InputError
from softnash_study.records import FLAG_FADING

#: sample fields :func:`trial_metrics` reads
METRIC_FIELDS = ("position", "target", "velocity", "force", "flags")


class TrialMetrics(NamedTuple):
    """The paper's per-trial metrics, in the units of their names."""

    rms_mm: float  #: RMS tracking error, mm
    conflict_J: float  #: conflict energy E_conflict, J
    assist_Ns: float  #: delivered assistance E_assist, N s
    nfi: float  #: non-fighting index E_conflict / E_assist (NaN where E_assist == 0)
    duration_s: float  #: T = n_used * dt, the time integrated over, s
    n_used: int  #: samples that entered the integrals
    n_fading_excluded: int  #: samples dropped by ``exclude_fades``
    n_nonfinite: int  #: samples dropped for a non-finite value


def _vec(samples: Mapping[str, np.ndarray], name: str, n: int | None) -> np.ndarray:
    if name not in samples:
        raise InputError(f"samples: field {name!r} is missing (need {', '.join(METRIC_FIELDS[:-1])})")
    arr = np.asarray(samples[name], dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"samples.{name}: expected shape (N, 3) but found {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise InputError(f"samples.{name}: expected {n} samples (as position) but found {arr.shape[0]}")
    return arr


def trial_metrics(samples: Mapping[str, np.ndarray], *, dt: float, exclude_fades: bool = False) -> TrialMetrics:
    """RMS error, conflict energy, E_assist and NFI of one trial.

    .. math::

        \\mathrm{RMS} = \\Bigl(\\frac{1}{T}\\int_0^T \\|p - q\\|^2 dt\\Bigr)^{1/2}
                      \\approx \\Bigl(\\frac{1}{N}\\sum_k \\|p_k - q_k\\|^2\\Bigr)^{1/2}  \\quad [\\times 10^3 \\text{ mm/m}]

        E_{conflict} = \\int_0^T \\max(0, -F_a \\cdot v)\\,dt \\approx \\sum_k \\max(0, -F_k \\cdot v_k)\\,dt \\quad [J]

        E_{assist} = \\int_0^T \\|F_a\\|\\,dt \\approx \\sum_k \\|F_k\\|\\,dt \\quad [N s]

        \\mathrm{NFI} = E_{conflict} / E_{assist}   (NaN when E_assist = 0, e.g. mode NONE)

    Parameters
    ----------
    samples
        Mapping with ``position``, ``target``, ``velocity``, ``force`` (each N x 3, SI
        units) and optionally ``flags`` (N, uint8 bit field).
    dt
        Sample period, s (``1 / sample_rate_hz``).
    exclude_fades
        Drop the samples flagged ``FLAG_FADING`` (needs ``flags``).

    Returns
    -------
    TrialMetrics
        All NaN (with ``n_used == 0``) when no sample is left.
    """
    if not (isinstance(dt, (int, float, np.floating)) and np.isfinite(dt) and dt > 0):
        raise InputError(f"dt: must be a finite number > 0, got {dt!r}")
    p = _vec(samples, "position", None)
    n = p.shape[0]
    q = _vec(samples, "target", n)
    v = _vec(samples, "velocity", n)
    f = _vec(samples, "force", n)
    keep = np.ones(n, dtype=bool)
    n_fade = 0
    if exclude_fades:
        if "flags" not in samples:
            raise InputError("samples: field 'flags' is needed to exclude the fade windows")
        flags = np.asarray(samples["flags"]).astype(np.int64)
        if flags.shape != (n,):
            raise InputError(f"samples.flags: expected shape ({n},) but found {flags.shape}")
        fading = (flags & FLAG_FADING) != 0
        n_fade = int(fading.sum())
        keep &= ~fading
    finite = np.isfinite(p).all(1) & np.isfinite(q).all(1) & np.isfinite(v).all(1) & np.isfinite(f).all(1)
    n_nonfinite = int((keep & ~finite).sum())
    keep &= finite
    n_used = int(keep.sum())
    if n_used == 0:
        nan = float("nan")
        return TrialMetrics(nan, nan, nan, nan, 0.0, 0, n_fade, n_nonfinite)
    e = p[keep] - q[keep]
    rms_m = float(np.sqrt(np.mean(np.einsum("ij,ij->i", e, e))))
    power = np.einsum("ij,ij->i", f[keep], v[keep])  # F . v, W
    conflict = float(np.sum(np.maximum(0.0, -power)) * dt)
    assist = float(np.sum(np.linalg.norm(f[keep], axis=1)) * dt)
    nfi = conflict / assist if assist > 0 else float("nan")
    return TrialMetrics(rms_m * 1e3, conflict, assist, nfi, n_used * float(dt), n_used, n_fade, n_nonfinite)


def minmax_normalise(values: np.ndarray) -> np.ndarray:
    """``(x - min x) / (max x - min x)`` over the finite entries; NaN stays NaN.

    Degenerate case: when ``max == min`` (one trial, or all equal) every finite entry
    is *at* the minimum, so its normalised value is 0 (we define 0/0 := 0 here).
    """
    x = np.asarray(values, dtype=float)
    out = np.full(x.shape, np.nan)
    ok = np.isfinite(x)
    if not ok.any():
        return out
    lo, hi = x[ok].min(), x[ok].max()
    out[ok] = 0.0 if hi == lo else (x[ok] - lo) / (hi - lo)
    return out


def balanced_scores(rms, conflict) -> np.ndarray:
    """BalancedScore of each trial of a set analysed together.

    .. math::

        p = \\frac{RMS - \\min RMS}{\\max RMS - \\min RMS},\\quad
        f = \\frac{E_c - \\min E_c}{\\max E_c - \\min E_c},\\quad
        \\mathrm{BalancedScore} = \\tfrac12 (1 - p) + \\tfrac12 (1 - f)

    min and max run over the trials passed in (the finite values); higher is better,
    the range is [0, 1].  A trial whose RMS or conflict is NaN gets NaN and does not
    enter the min/max.  If ``max == min`` for a metric, its normalised value is 0 for
    every trial (each is at the minimum), so that metric contributes 1/2.

    Parameters
    ----------
    rms, conflict
        Equal-length 1-D sequences (any consistent units).
    """
    r = np.asarray(rms, dtype=float).ravel()
    c = np.asarray(conflict, dtype=float).ravel()
    if r.shape != c.shape:
        raise InputError(f"balanced_scores: rms and conflict must have the same length, got {r.size} and {c.size}")
    ok = np.isfinite(r) & np.isfinite(c)
    out = np.full(r.shape, np.nan)
    if ok.any():
        p = minmax_normalise(r[ok])
        f = minmax_normalise(c[ok])
        out[ok] = 0.5 * (1.0 - p) + 0.5 * (1.0 - f)
    return out
