"""YAML reading with errors that name the file, the field path, the value and the line.

Shared by every loader of user files (protocols, schedules, questionnaire items,
scripted answers): :func:`read_text_file` refuses missing, unreadable, binary and
non-UTF-8 files; :func:`parse_yaml` returns the data and its node tree (for line
numbers) and refuses YAML syntax errors and duplicate keys;
:func:`format_validation_error` turns a pydantic ``ValidationError`` into one line
such as ``modes[3].tau: must be >= 0, got -1 (line 42)``.

Message rules of :func:`format_validation_error`
------------------------------------------------
- The path is pydantic's location written as ``a.b[3].c`` (list indices 0-based);
  ``(root)`` for the top level.
- ``(line N)`` is the line of the offending value; for a mapping or list value (a
  model-level check, a missing field) it is the line of the key that owns it.
- ``got <value>`` follows the reason (not for a missing field; ``got a mapping`` for
  a mapping).
- A union such as ``float | list[float] | list[list[float]]`` (a weight given as a
  scalar, a 3-vector or a 3x3 matrix) is reported once: for a list, the error of
  the matching member (``controller.S[1]: must be a number, got a``), otherwise
  ``must be a number, a list of numbers or a list of lists of numbers``.
- Several missing fields of one mapping are reported together.
- A model-level check may name the field it is about by starting its message with
  that field's path relative to the model, e.g. ``ValueError("max_force_N: must not
  exceed ...")`` or ``"min_m[0] must be < max_m[0]"``: the error is then reported at
  that field, with its line and value.
- Further errors are counted and named at the end: ``(+2 more: trial.duration_s, ...)``.
"""

from __future__ import annotations

import difflib
import json
import re
import typing
from pathlib import Path
from typing import Any, NamedTuple, Optional, Type

import yaml
from pydantic import BaseModel, ValidationError

from softnash_study.errors import InputError, ProtocolError

# --------------------------------------------------------------------------- node tree


def _loc_str(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(root)"


class _Found(NamedTuple):
    node: Optional[yaml.Node]  # the deepest node reached
    key: Optional[yaml.Node]  # the mapping key that owns ``node`` (None for a list item or the root)
    complete: bool  # whether the whole location was found


def _walk(root: Optional[yaml.Node], loc: tuple) -> _Found:
    node, key = root, None
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == str(part):
                    node, key = v, k
                    break
            else:
                return _Found(node, key, False)
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
            node, key = node.value[part], None
        else:
            return _Found(node, key, False)
    return _Found(node, key, True)


def _node_for(root: Optional[yaml.Node], loc: tuple) -> Optional[yaml.Node]:
    """Walk a composed YAML node tree along a pydantic error location; return the deepest node found."""
    return _walk(root, loc).node


def _line_of(found: _Found) -> Optional[int]:
    """1-based line to cite: a scalar's own line, a collection's key line (else its first line)."""
    if found.node is None:
        return None
    anchor = found.key if (found.key is not None and not isinstance(found.node, yaml.ScalarNode)) else found.node
    return anchor.start_mark.line + 1


# --------------------------------------------------------------------------- values and messages


_BARE = re.compile(r"^[A-Za-z0-9_.+\-/]+$")


def _short(value: Any) -> str:
    """A value as the user wrote it, on one line, at most 60 characters."""
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, str):
        text = value if _BARE.match(value) else json.dumps(value)
    else:
        text = json.dumps(value, default=str)
    text = text.replace("\n", " ").replace("\r", " ")
    return text if len(text) <= 60 else text[:57] + "..."


_REPLACEMENTS = [
    ("Value error, ", ""),
    ("Assertion failed, ", ""),
    ("Input should be greater than or equal to", "must be >="),
    ("Input should be greater than", "must be >"),
    ("Input should be less than or equal to", "must be <="),
    ("Input should be less than", "must be <"),
    ("Input should be a finite number", "must be finite"),
    ("Field required", "required field is missing"),
    ("Input should be", "must be"),
]


def _reason(err: dict, *, schema: str) -> str:
    """The reason of one pydantic error in plain words (without the value)."""
    kind, ctx = err["type"], err.get("ctx") or {}
    if kind == "extra_forbidden":
        return f"unknown key (not in the {schema} schema)"
    if kind in ("float_type", "float_parsing"):
        return "must be a number"
    if kind in ("int_type", "int_parsing", "int_from_float", "int_parsing_size"):
        return "must be an integer"
    if kind in ("bool_type", "bool_parsing"):
        return "must be true or false"
    if kind in ("string_type",):
        return "must be a string"
    if kind in ("list_type", "tuple_type"):
        return "must be a list"
    if kind in ("dict_type", "model_type", "model_attributes_type", "dataclass_type"):
        return "must be a mapping (key: value pairs)"
    if kind == "too_short" and "min_length" in ctx:
        n = ctx["min_length"]
        return f"must have at least {n} item{'s' if n != 1 else ''}"
    if kind == "too_long" and "max_length" in ctx:
        n = ctx["max_length"]
        return f"must have at most {n} item{'s' if n != 1 else ''}"
    if kind == "string_pattern_mismatch" and "pattern" in ctx:
        return f"must match the pattern {ctx['pattern']}"
    if kind == "string_too_short" and "min_length" in ctx:
        return f"must have at least {ctx['min_length']} character{'s' if ctx['min_length'] != 1 else ''}"
    msg = err["msg"]
    for old, new in _REPLACEMENTS:
        msg = msg.replace(old, new)
    if "inhomogeneous" in msg:  # numpy's message for a ragged nested list
        msg = "the rows of a matrix must all have the same length"
    return msg


# union members pydantic tries for a weight (scalar | vector | matrix); their names are not field names
_UNION_TAGS = {
    "float": "a number",
    "int": "an integer",
    "str": "a string",
    "bool": "true or false",
    "list[float]": "a list of numbers",
    "list[int]": "a list of integers",
    "list[list[float]]": "a list of lists of numbers",
}


def _is_tag(part: Any) -> bool:
    return isinstance(part, str) and (part in _UNION_TAGS or part.startswith("function-"))


def _value_at(data: Any, loc: tuple) -> tuple[bool, Any]:
    for part in loc:
        if isinstance(data, dict) and part in data:
            data = data[part]
        elif isinstance(data, list) and isinstance(part, int) and 0 <= part < len(data):
            data = data[part]
        else:
            return False, None
    return True, data


class _Issue(NamedTuple):
    loc: tuple  # location without union tags
    reason: str
    has_value: bool
    value: Any


def _union_issue(errors: list[dict], i: int, tag_at: int, *, schema: str) -> tuple[_Issue, set[int]]:
    """Collapse the member errors of one union (the errors sharing ``errors[i]``'s prefix) into one issue."""
    prefix = tuple(errors[i]["loc"][:tag_at])
    members = [j for j, e in enumerate(errors)
               if tuple(e["loc"][:tag_at]) == prefix and len(e["loc"]) > tag_at and _is_tag(e["loc"][tag_at])]
    tags = []
    for j in members:
        t = errors[j]["loc"][tag_at]
        if t not in tags:
            tags.append(t)
    # the union's own input: the error whose location ends at the member tag carries it
    whole = next((errors[j]["input"] for j in members if len(errors[j]["loc"]) == tag_at + 1 and "input" in errors[j]),
                 None)
    if isinstance(whole, list):
        want = "list[list[float]]" if whole and all(isinstance(v, list) for v in whole) else "list[float]"
        if want not in tags:
            want = next((t for t in tags if t.startswith("list")), None)
        picks = [j for j in members if errors[j]["loc"][tag_at] == want]
        if picks:
            e = errors[picks[0]]
            rest = tuple(p for p in e["loc"][tag_at + 1:] if not _is_tag(p))
            return _Issue(prefix + rest, _reason(e, schema=schema), "input" in e, e.get("input")), set(members)
    named = [_UNION_TAGS.get(t, t) for t in tags if not str(t).startswith("function-")]
    if len(named) > 1:
        reason = "must be " + ", ".join(named[:-1]) + " or " + named[-1]
    elif named:
        reason = "must be " + named[0]
    else:
        reason = _reason(errors[i], schema=schema)
    return _Issue(prefix, reason, True, whole), set(members)


_LEADING_PATH = re.compile(r"^(?P<path>[A-Za-z_]\w*(?:\[\d+\])*(?:\.[A-Za-z_]\w*(?:\[\d+\])*)*)(?P<colon>:)?\s+(?P<rest>.+)$", re.S)


def _parse_path(text: str) -> tuple:
    out: list = []
    for name, idx in re.findall(r"([A-Za-z_]\w*)|\[(\d+)\]", text):
        out.append(name if name else int(idx))
    return tuple(out)


def _relocate(issue: _Issue, err: dict, root: Optional[yaml.Node]) -> _Issue:
    """A model-level check whose message starts with a field path is reported at that field."""
    if err["type"] not in ("value_error", "assertion_error") or not isinstance(err.get("input"), dict):
        return issue
    m = _LEADING_PATH.match(issue.reason)
    if not m:
        return issue
    rel, rest = _parse_path(m["path"]), m["rest"].strip()
    if not m["colon"] and not re.match(r"^[a-z]", rest):
        return issue  # e.g. "fade_in_s + fade_out_s must ...": an expression, not one field
    found, value = _value_at(err["input"], rel)
    if not found or not _walk(root, issue.loc + rel).complete and root is not None:
        return issue
    has_value = not re.search(r"\bgot\b", rest)
    return _Issue(issue.loc + rel, rest, has_value, value)


# --------------------------------------------------------------------------- schema hints


def _unwrap_models(annotation: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation may hold (through Optional, Union, list, Annotated)."""
    out: list[type[BaseModel]] = []
    stack = [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            out.append(a)
            continue
        stack.extend(typing.get_args(a))
    return out


def _model_at(model: Optional[type[BaseModel]], loc: tuple) -> Optional[type[BaseModel]]:
    """The pydantic model whose field set applies at ``loc`` (the parent of an unknown key)."""
    for part in loc:
        if model is None:
            return None
        if isinstance(part, int):
            continue
        field = model.model_fields.get(str(part))
        if field is None:
            return None
        models = _unwrap_models(field.annotation)
        model = models[0] if len(models) == 1 else None
    return model


def _unknown_key_hint(model: Optional[type[BaseModel]], loc: tuple, missing: list[str]) -> str:
    """``; did you mean X?`` from the model's fields (or the missing fields of the same mapping)."""
    if not isinstance(loc[-1], str):
        return ""
    parent = _model_at(model, loc[:-1])
    names = list(parent.model_fields) if parent is not None else list(missing)
    close = difflib.get_close_matches(loc[-1], names, n=1, cutoff=0.6)
    if close:
        return f"; did you mean {close[0]}?"
    if parent is not None and len(names) <= 8:
        return f"; allowed keys: {', '.join(names)}"
    return ""


# --------------------------------------------------------------------------- the one line


def _issues(errors: list[dict], root: Optional[yaml.Node], *, schema: str) -> list[_Issue]:
    used: set[int] = set()
    out: list[_Issue] = []
    for i, e in enumerate(errors):
        if i in used:
            continue
        loc = tuple(e["loc"])
        tag_at = next((k for k, p in enumerate(loc) if isinstance(p, str) and p in _UNION_TAGS), None)
        if tag_at is not None:
            issue, members = _union_issue(errors, i, tag_at, schema=schema)
            used |= members
        else:
            used.add(i)
            clean = tuple(p for p in loc if not _is_tag(p))
            # a model-level check (its input is the whole mapping) names its values in its message
            model_level = e["type"] in ("value_error", "assertion_error") and isinstance(e.get("input"), dict)
            issue = _Issue(clean, _reason(e, schema=schema), e["type"] != "missing" and not model_level and "input" in e,
                           e.get("input"))
            issue = _relocate(issue, e, root)
        if e["type"] == "missing":
            issue = issue._replace(has_value=False)
        out.append(issue)
    return out


def format_validation_error(err: ValidationError, root: Optional[yaml.Node], *, prefix: str = "",
                            schema: str = "protocol", model: Optional[type[BaseModel]] = None) -> str:
    """One line for a pydantic ValidationError: the first issue in full, the others counted.

    Parameters
    ----------
    err
        The pydantic error.
    root
        The YAML node tree of the validated data (from :func:`parse_yaml`), for line numbers.
    prefix
        Prepended to every field path (e.g. ``"modes[2].overrides."``).
    schema
        The word used in ``unknown key (not in the <schema> schema)``.
    model
        The validated model class, if known: an unknown key then gets a suggestion
        (``did you mean mass_kg?``) or the list of allowed keys.
    """
    issues = _issues(err.errors(include_url=False), root, schema=schema)
    # a misspelt key shows as an unknown key plus a missing one: report the unknown key first
    unknown = [x for x in issues if x.reason.startswith("unknown key")]
    missing_names = {x.loc[:-1]: [] for x in issues}
    for x in issues:
        if x.reason == "required field is missing" and x.loc:
            missing_names[x.loc[:-1]].append(str(x.loc[-1]))
    if issues[0].reason == "required field is missing":
        typo = next((u for u in unknown if u.loc[:-1] == issues[0].loc[:-1]), None)
        if typo is not None:
            issues.remove(typo)
            issues.insert(0, typo)
    first = issues[0]
    missing = [x for x in issues if x.reason == "required field is missing" and x.loc[:-1] == first.loc[:-1]]
    hint = ""
    if first.reason == "required field is missing" and len(missing) > 1:
        loc = first.loc[:-1]
        names = ", ".join(str(x.loc[-1]) for x in missing)
        head = f"{prefix}{_loc_str(loc) if loc else '(root)'}: required fields are missing: {names}"
        line = _line_of(_walk(root, loc))
        rest = [x for x in issues if x not in missing]
    else:
        loc = first.loc
        reason = first.reason
        got = f", got {_short(first.value)}" if first.has_value else ""
        head = f"{prefix}{_loc_str(loc)}: {reason}{got}"
        found = _walk(root, loc)
        if not found.complete and reason == "required field is missing":
            found = _walk(root, loc[:-1])
        line = _line_of(found)
        rest = issues[1:]
        if reason.startswith("unknown key") and loc:
            hint = _unknown_key_hint(model, loc, missing_names.get(loc[:-1], []))
    text = head + (f" (line {line})" if line is not None else "") + hint
    if rest:
        shown = [prefix + _loc_str(x.loc) for x in rest[:3]]
        text += f" (+{len(rest)} more: {', '.join(shown)}{', ...' if len(rest) > 3 else ''})"
    return " ".join(text.split())


# --------------------------------------------------------------------------- files and YAML


def read_text_file(path: Path, *, what: str = "file", error: Type[InputError] = ProtocolError) -> str:
    """Read a UTF-8 text file or raise ``error`` with a one-line reason."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: is a directory, not a {what}") from None
    except PermissionError:
        raise error(f"{path}: cannot read {what}: permission denied") from None
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror or exc}") from None
    if b"\x00" in data:
        raise error(f"{path}: binary data, not a YAML {what}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start}), not a YAML {what}") from None
    return text.removeprefix("\ufeff")


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, with YAML 1.2 floats: ``4.0e5`` and ``1e-3`` are numbers.

    PyYAML follows YAML 1.1, where a float needs a dot and a signed exponent, so
    ``4.0e5`` would load as the *string* "4.0e5" (pydantic's lax mode then happens
    to convert it, but JSON Schema validation, strict fields and every other reader
    of the data would see a string).
    """


_FLOAT = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_Loader.yaml_implicit_resolvers = {
    first: [(tag, _FLOAT if tag == "tag:yaml.org,2002:float" else regexp) for tag, regexp in resolvers]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


def _check_duplicate_keys(root: Optional[yaml.Node], *, source: str, error: Type[InputError]) -> None:
    """Refuse a mapping that repeats a key (PyYAML would silently keep the last value)."""
    stack: list[tuple[yaml.Node, tuple]] = [(root, ())] if root is not None else []
    seen_nodes: set[int] = set()
    while stack:
        node, loc = stack.pop()
        if id(node) in seen_nodes:  # an alias repeats a node: check it once
            continue
        seen_nodes.add(id(node))
        if isinstance(node, yaml.MappingNode):
            first: dict[str, yaml.Node] = {}
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value != "<<":
                    if k.value in first:
                        raise error(f"{source}: {_loc_str(loc + (k.value,))}: duplicate key (first at line "
                                    f"{first[k.value].start_mark.line + 1}) (line {k.start_mark.line + 1})")
                    first[k.value] = k
                    stack.append((v, loc + (k.value,)))
                else:
                    stack.append((v, loc))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, loc + (i,)) for i, v in enumerate(node.value))


def parse_yaml(text: str, *, source: str, error: Type[InputError] = ProtocolError) -> tuple[Any, Optional[yaml.Node]]:
    """Parse YAML text into Python data and its node tree (for line numbers).

    Raises ``error`` with one line for a syntax error (with line and column), an
    unsupported tag or an invalid value (e.g. a date ``2020-13-45``), and a key that
    appears twice in one mapping.
    """
    try:
        root = yaml.compose(text, Loader=_Loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        raise error(f"{source}: YAML syntax error: {problem}{where}") from None
    except yaml.YAMLError as exc:
        raise error(f"{source}: YAML error: {' '.join(str(exc).split())}") from None
    _check_duplicate_keys(root, source=source, error=error)
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as exc:  # e.g. an unsupported tag such as !!python/object
        mark = exc.problem_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        raise error(f"{source}: YAML error: {problem}{where}") from None
    except (yaml.YAMLError, ValueError, OverflowError, RecursionError) as exc:
        raise error(f"{source}: YAML error: invalid value: {' '.join(str(exc).split())}") from None
    return data, root
