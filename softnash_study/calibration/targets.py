"""The TABLE of per-mode targets: a long CSV, a YAML mapping, or an exported trials.csv.

Each target is the mean of participant means of one metric in one mode, with an
optional spread.  Its *scale* ``s`` (the denominator of the loss, see
docs/calibration.md) is, in this order of preference:

- the standard error from a 95 % CI of the mean: ``s = (ci_high - ci_low) / (2 * 1.96)``;
- ``s = sd / sqrt(n)`` when the SD of participant means and their number are given;
- ``s = sd`` when only the SD is given (a conservative scale);
- otherwise the default ``s = 0.1 * max(|mean| over the modes of that metric)``
  (10 % of the metric's largest level, so that a mean of 0, e.g. conflict without a
  fixture, still has a scale).
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from softnash_study.errors import InputError

METRICS = ("rms_mm", "conflict_J", "nfi", "balanced_score")
Z95 = 1.959963984540054
DEFAULT_REL_SCALE = 0.1


@dataclass(frozen=True)
class Target:
    mode: str
    metric: str
    mean: float
    sd: Optional[float] = None
    n: Optional[int] = None
    ci: Optional[tuple[float, float]] = None
    scale: float = math.nan  # filled in by :func:`_with_scales`

    @property
    def interval(self) -> tuple[float, float]:
        """95 % interval of the target mean: the CI if given, else mean +- 1.96 s."""
        if self.ci is not None:
            return self.ci
        return (self.mean - Z95 * self.scale, self.mean + Z95 * self.scale)


@dataclass(frozen=True)
class TargetTable:
    targets: tuple[Target, ...]
    sha256: str
    source: str

    def get(self, mode: str, metric: str) -> Optional[Target]:
        for t in self.targets:
            if t.mode == mode and t.metric == metric:
                return t
        return None

    @property
    def metrics(self) -> list[str]:
        return [m for m in METRICS if any(t.metric == m for t in self.targets)]


def _num(value, *, where: str, field: str, positive: bool = False) -> Optional[float]:
    if value is None or (isinstance(value, str) and value.strip() == ""):
        return None
    if isinstance(value, bool):
        raise InputError(f"{where}: {field} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {field} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InputError(f"{where}: {field} must be finite, got {value!r}")
    if positive and x <= 0:
        raise InputError(f"{where}: {field} must be > 0, got {value!r}")
    return x


def _target(mode: str, metric: str, cell, *, where: str, modes: list[str]) -> Target:
    if mode not in modes:
        raise InputError(f"{where}: unknown mode {mode!r} (the protocol's modes: {', '.join(modes)})")
    if metric not in METRICS:
        raise InputError(f"{where}: unknown metric {metric!r} (one of {', '.join(METRICS)})")
    if not isinstance(cell, dict):
        cell = {"mean": cell}
    unknown = set(cell) - {"mean", "sd", "n", "ci_low", "ci_high"}
    if unknown:
        raise InputError(f"{where}: unknown field {sorted(unknown)[0]!r} (mean, sd, n, ci_low, ci_high)")
    mean = _num(cell.get("mean"), where=where, field="mean")
    if mean is None:
        raise InputError(f"{where}: mean is missing")
    sd = _num(cell.get("sd"), where=where, field="sd", positive=True)
    n = _num(cell.get("n"), where=where, field="n", positive=True)
    if n is not None and n != int(n):
        raise InputError(f"{where}: n must be a whole number, got {cell.get('n')!r}")
    lo = _num(cell.get("ci_low"), where=where, field="ci_low")
    hi = _num(cell.get("ci_high"), where=where, field="ci_high")
    ci = None
    if (lo is None) != (hi is None):
        raise InputError(f"{where}: give both ci_low and ci_high, or neither")
    if lo is not None:
        if not lo < hi:
            raise InputError(f"{where}: ci_low must be < ci_high, got {lo} and {hi}")
        if not lo <= mean <= hi:
            raise InputError(f"{where}: mean {mean} lies outside its CI [{lo}, {hi}]")
        ci = (lo, hi)
    return Target(mode=mode, metric=metric, mean=mean, sd=sd, n=None if n is None else int(n), ci=ci)


def _with_scales(targets: list[Target]) -> list[Target]:
    out = []
    for t in targets:
        if t.ci is not None:
            s = (t.ci[1] - t.ci[0]) / (2 * Z95)
        elif t.sd is not None:
            s = t.sd / math.sqrt(t.n) if t.n else t.sd
        else:
            level = max(abs(u.mean) for u in targets if u.metric == t.metric)
            s = DEFAULT_REL_SCALE * level if level > 0 else 1.0
        out.append(Target(t.mode, t.metric, t.mean, t.sd, t.n, t.ci, float(s)))
    return out


def _from_trials_csv(rows: list[dict], *, source: str, modes: list[str]) -> list[Target]:
    """Per mode: the mean over participants of their per-mode means, the SD of those and their number."""
    per: dict[tuple[str, str], dict[str, list[float]]] = {}
    for i, r in enumerate(rows, start=2):
        if str(r.get("complete", "true")).strip().lower() not in ("true", "1", ""):
            continue
        mode = r["mode"]
        if mode not in modes:
            raise InputError(f"{source}: line {i}: unknown mode {mode!r} (the protocol's modes: {', '.join(modes)})")
        for m in METRICS:
            x = _num(r.get(m), where=f"{source}: line {i}", field=m)
            if x is not None:
                per.setdefault((mode, m), {}).setdefault(r["participant"], []).append(x)
    out = []
    for (mode, m), by_p in per.items():
        means = np.array([np.mean(v) for v in by_p.values()])
        sd = float(np.std(means, ddof=1)) if len(means) > 1 else None
        out.append(Target(mode=mode, metric=m, mean=float(means.mean()), sd=sd if sd and sd > 0 else None,
                          n=len(means)))
    return out


def _from_csv(text: str, *, source: str, modes: list[str]) -> list[Target]:
    reader = csv.DictReader(io.StringIO(text))
    cols = reader.fieldnames or []
    if "participant" in cols and "mode" in cols:
        return _from_trials_csv(list(reader), source=source, modes=modes)
    for need in ("mode", "metric", "mean"):
        if need not in cols:
            raise InputError(f"{source}: the CSV needs the columns mode, metric, mean (optional sd, n, ci_low, "
                             f"ci_high), or is a trials.csv of `softnash export`; column {need!r} is missing")
    out = []
    for i, r in enumerate(reader, start=2):
        cell = {k: r.get(k) for k in ("mean", "sd", "n", "ci_low", "ci_high") if k in cols}
        extra = [k for k in cols if k not in ("mode", "metric", "mean", "sd", "n", "ci_low", "ci_high")]
        if extra:
            raise InputError(f"{source}: unknown column {extra[0]!r}")
        out.append(_target(r["mode"], r["metric"], cell, where=f"{source}: line {i}", modes=modes))
    return out


def _from_yaml(text: str, *, source: str, modes: list[str]) -> list[Target]:
    from softnash_study.config.yamlio import parse_yaml

    data, _ = parse_yaml(text, source=source, error=InputError)
    if not isinstance(data, dict) or set(data) - {"targets"} or not isinstance(data.get("targets"), dict):
        raise InputError(f"{source}: a target YAML is a mapping 'targets: {{MODE: {{metric: mean or "
                         f"{{mean, sd, n, ci_low, ci_high}}}}}}'")
    out = []
    for mode, cells in data["targets"].items():
        if not isinstance(cells, dict):
            raise InputError(f"{source}: targets.{mode}: must be a mapping of metrics")
        for metric, cell in cells.items():
            out.append(_target(str(mode), str(metric), cell, where=f"{source}: targets.{mode}.{metric}", modes=modes))
    return out


def load_targets(path: Path, *, modes: list[str]) -> TargetTable:
    """Read TABLE; refuses unknown modes or metrics, non-numeric cells and reversed CIs with one line."""
    from softnash_study.config.yamlio import read_text_file

    path = Path(path)
    text = read_text_file(path, what="target table", error=InputError)
    source = f"--target {path}"
    if path.suffix.lower() == ".csv":
        targets = _from_csv(text, source=source, modes=modes)
    elif path.suffix.lower() in (".yaml", ".yml"):
        targets = _from_yaml(text, source=source, modes=modes)
    else:
        raise InputError(f"{source}: must be a .csv or .yaml file")
    seen = set()
    for t in targets:
        if (t.mode, t.metric) in seen:
            raise InputError(f"{source}: {t.mode} {t.metric} is given twice")
        seen.add((t.mode, t.metric))
    if not targets:
        raise InputError(f"{source}: no targets in the table")
    return TargetTable(tuple(_with_scales(targets)), sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
                       source=str(path))
