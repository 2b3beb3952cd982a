"""Fitted values written into a copy of the protocol text: only the changed values, comments kept.

The YAML node tree gives each value's place in the text.  A value present in the
text is replaced in place (a list in flow style ``[a, b]``); a value that the file
leaves to its default is inserted into the nearest mapping that is in the file (a
flow mapping such as ``population: {}`` gets ``{key: value}``, a block mapping a new
line at its indentation).  The result is re-parsed and must give the intended values.
"""

from __future__ import annotations

from typing import Any, Sequence

import yaml

from softnash_study.config.yamlio import _Loader


def _fmt(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(value)).replace("e+", "e")  # shortest exact float text; YAML 1.2 reads it back


def _nested(keys: Sequence, value: Any) -> str:
    text = _fmt(value)
    for k in reversed(keys[1:]):
        text = f"{{{k}: {text}}}"
    return f"{keys[0]}: {text}"


def _child(node, key):
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            if k.value == key:
                return v
    elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(node.value):
        return node.value[key]
    return None


def _last_leaf(node):
    while isinstance(node, (yaml.MappingNode, yaml.SequenceNode)) and not node.flow_style and node.value:
        last = node.value[-1]
        node = last[1] if isinstance(node, yaml.MappingNode) else last
    return node


def _edit_one(text: str, keys: Sequence, value: Any, data: Any) -> str:
    root = yaml.compose(text, Loader=_Loader)
    node, i = root, 0
    while i < len(keys):
        child = _child(node, keys[i])
        if child is None:
            break
        node, i = child, i + 1
    if i == len(keys):
        a, b = node.start_mark.index, node.end_mark.index
        return text[:a] + _fmt(value) + text[b:]
    if not isinstance(node, yaml.MappingNode):
        raise ValueError(f"cannot insert {keys} into a {type(node).__name__}")
    rest = list(keys[i:])
    ints = [j for j, k in enumerate(rest) if isinstance(k, int)]
    if ints:  # a list element of a list the file leaves to its default: write the whole list
        sub = data
        for k in keys[:i + ints[0]]:
            sub = sub[k]
        rest, value = rest[:ints[0]], sub
    item = _nested(rest, value)
    if node.flow_style:
        close = node.end_mark.index - 1  # the closing brace
        sep = ", " if node.value else ""
        return text[:close] + sep + item + text[close:]
    col = node.value[0][0].start_mark.column
    end = _last_leaf(node).end_mark.index
    eol = text.find("\n", end)
    eol = len(text) if eol < 0 else eol
    return text[:eol] + "\n" + " " * col + item + text[eol:]


def edit_protocol_text(text: str, edits: Sequence[tuple[Sequence, Any]], data: Any, *,
                       header: Sequence[str] = ()) -> str:
    """``text`` with each ``(keys, value)`` set and ``header`` lines prepended as ``# `` comments.

    ``data`` is the new protocol as plain data (it supplies a whole list when one element is set).
    """
    for keys, value in edits:
        text = _edit_one(text, keys, value, data)
    block = "".join(f"# {line}\n" if line else "#\n" for line in header)
    return block + text
