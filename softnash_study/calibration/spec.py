"""The SPEC of free values: protocol paths with bounds (``path=lo:hi[:log]`` or a YAML file).

A path names a value in the protocol as it is validated (defaults included), with
dots: ``population.effort_scale``, ``controller.R_r``, ``controller.classic.stiffness_N_per_m``,
``modes.CLASSIC.overrides.S`` (a mode by its name), ``target.amplitude_m.0`` (a list
element by its index).

A path may name a number or a list of numbers (a population range ``[low, high]``,
a 3-vector).  A list moves as a whole: its *value* is the mean of its elements and
setting it to ``v`` multiplies every element by ``v / mean``, so a population range
keeps its relative spread and its sign (``effort_scale: [0.7, 1.4]`` at value 1.4
becomes ``[0.933, 1.867]``).  A matrix or a non-numeric value is refused.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from softnash_study.config.protocol import Protocol
from softnash_study.errors import InputError, ProtocolError


@dataclass(frozen=True)
class FreeParam:
    path: str
    low: float
    high: float
    log: bool = False

    def to_unit(self, value: float) -> float:
        """The optimiser's coordinate: ``log(value)`` for a log parameter, else the value."""
        return math.log(value) if self.log else value

    def from_unit(self, u: float) -> float:
        return math.exp(u) if self.log else u

    @property
    def unit_bounds(self) -> tuple[float, float]:
        return (self.to_unit(self.low), self.to_unit(self.high))


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def resolve(data: dict, path: str) -> list:
    """Concrete keys of ``path`` in the dumped protocol ``data`` (mode names become list indices)."""
    where = f"--free {path}"
    node: Any = data
    keys: list = []
    for part in path.split("."):
        if isinstance(node, dict):
            if part not in node:
                known = ", ".join(sorted(node)) if node else "none"
                raise InputError(f"{where}: unknown path: {'.'.join(map(str, keys + [part]))} (known here: {known})")
            keys.append(part)
            node = node[part]
        elif isinstance(node, list) and keys == ["modes"]:
            names = [m["name"] for m in node]
            if part not in names:
                raise InputError(f"{where}: unknown mode {part!r} (the protocol's modes: {', '.join(names)})")
            keys.append(names.index(part))
            node = node[names.index(part)]
        elif isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise InputError(f"{where}: {part!r} is not an index of a list of {len(node)} (0..{len(node) - 1})")
            keys.append(int(part))
            node = node[int(part)]
        else:
            raise InputError(f"{where}: unknown path: {'.'.join(map(str, keys))} is a value, not a mapping")
    if node is None:
        raise InputError(f"{where}: the value is not set (null); set a number in the protocol first")
    if not (_is_num(node) or (isinstance(node, list) and node and all(_is_num(x) for x in node))):
        raise InputError(f"{where}: not a number or a list of numbers, got {node!r}")
    if isinstance(node, list) and abs(sum(node)) == 0:
        raise InputError(f"{where}: a list of mean 0 cannot be scaled; name one element ({path}.0)")
    return keys


def get_value(data: dict, keys: Sequence) -> float:
    node: Any = data
    for k in keys:
        node = node[k]
    return float(sum(node) / len(node)) if isinstance(node, list) else float(node)


def set_value(data: dict, keys: Sequence, value: float) -> Any:
    """Set the value at ``keys`` in place; returns what was written (a number or the scaled list)."""
    node: Any = data
    for k in keys[:-1]:
        node = node[k]
    old = node[keys[-1]]
    if isinstance(old, list):
        f = value / (sum(old) / len(old))
        new: Any = [float(x) * f for x in old]
    elif isinstance(old, int) and not isinstance(old, bool) and float(value).is_integer():
        new = int(value)
    else:
        new = float(value)
    node[keys[-1]] = new
    return new


def protocol_data(protocol: Protocol) -> dict:
    return protocol.model_dump(mode="json")


def apply_values(protocol: Protocol, params: Sequence[FreeParam], values: Sequence[float]) -> tuple[Protocol, dict]:
    """The protocol with ``values`` set; returns it and ``{path: written value}``."""
    data = copy.deepcopy(protocol_data(protocol))
    written = {}
    for p, v in zip(params, values):
        written[p.path] = set_value(data, resolve(data, p.path), v)
    try:
        return Protocol.model_validate(data), written
    except Exception as exc:  # pydantic ValidationError: one line naming the first problem
        errs = getattr(exc, "errors", lambda: [])()
        msg = errs[0]["msg"] if errs else str(exc)
        loc = ".".join(str(x) for x in errs[0]["loc"]) if errs else ""
        shown = ", ".join(f"{p.path}={v:g}" for p, v in zip(params, values))
        raise ProtocolError(f"--free: the protocol is invalid at {shown}: {loc}: {msg}") from None


def _bounds(path: str, lo, hi, log) -> FreeParam:
    where = f"--free {path}"
    try:
        lo_f, hi_f = float(lo), float(hi)
    except (TypeError, ValueError):
        raise InputError(f"{where}: bounds must be numbers, got {lo!r}:{hi!r}") from None
    if not (math.isfinite(lo_f) and math.isfinite(hi_f)):
        raise InputError(f"{where}: bounds must be finite, got {lo}:{hi}")
    if not lo_f < hi_f:
        raise InputError(f"{where}: bounds reversed or empty: low {lo_f:g} must be < high {hi_f:g}")
    if log and lo_f <= 0:
        raise InputError(f"{where}: a log-scaled parameter needs low > 0, got {lo_f:g}")
    return FreeParam(path=path, low=lo_f, high=hi_f, log=bool(log))


def parse_free_option(text: str) -> FreeParam:
    """``path=lo:hi`` or ``path=lo:hi:log``."""
    if "=" not in text:
        raise InputError(f"--free {text}: expected path=low:high[:log]")
    path, rng = text.split("=", 1)
    parts = rng.split(":")
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] not in ("log", "lin")):
        raise InputError(f"--free {text}: expected path=low:high[:log]")
    return _bounds(path.strip(), parts[0], parts[1], len(parts) == 3 and parts[2] == "log")


def load_spec_file(path: Path) -> list[FreeParam]:
    """``free: {path: [low, high] | {low, high, log}}`` in a YAML file."""
    from softnash_study.config.yamlio import parse_yaml, read_text_file

    text = read_text_file(Path(path), what="SPEC file", error=InputError)
    data, _ = parse_yaml(text, source=f"--free {path}", error=InputError)
    if not isinstance(data, dict) or set(data) != {"free"} or not isinstance(data["free"], dict) or not data["free"]:
        raise InputError(f"--free {path}: a SPEC file is a mapping 'free: {{path: [low, high] or {{low, high, log}}}}'")
    out = []
    for key, b in data["free"].items():
        if isinstance(b, list) and len(b) == 2:
            out.append(_bounds(str(key), b[0], b[1], False))
        elif isinstance(b, dict) and set(b) <= {"low", "high", "log"} and {"low", "high"} <= set(b):
            out.append(_bounds(str(key), b["low"], b["high"], bool(b.get("log", False))))
        else:
            raise InputError(f"--free {key}: bounds must be [low, high] or {{low, high, log}}, got {b!r}")
    return out


def parse_spec(items: Sequence[str]) -> list[FreeParam]:
    """Each ``--free`` item is a SPEC file (ending .yaml/.yml) or ``path=lo:hi[:log]``."""
    out: list[FreeParam] = []
    for it in items:
        if "=" not in it and it.lower().endswith((".yaml", ".yml")):
            out += load_spec_file(Path(it))
        else:
            out.append(parse_free_option(it))
    if not out:
        raise InputError("--free: name at least one value to fit (path=low:high[:log] or a SPEC file)")
    paths = [p.path for p in out]
    dup = next((p for p in paths if paths.count(p) > 1), None)
    if dup:
        raise InputError(f"--free {dup}: given twice")
    return out


def check_spec(protocol: Protocol, params: Sequence[FreeParam]) -> None:
    """Every path exists and is numeric, and the protocol is valid at both ends of every bound."""
    data = protocol_data(protocol)
    base = [get_value(data, resolve(data, p.path)) for p in params]
    for i, p in enumerate(params):
        for end in (p.low, p.high):
            vals = list(base)
            vals[i] = end
            apply_values(protocol, params, vals)
