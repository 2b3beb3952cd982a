"""Line numbers for hand-made validation messages (the node tree of :func:`softnash_study.config.yamlio.parse_yaml`)."""

from __future__ import annotations

from typing import Optional, Sequence, Union

import yaml

Loc = Sequence[Union[str, int]]


def node_at(root: Optional[yaml.Node], loc: Loc) -> Optional[yaml.Node]:
    """The deepest node of ``root`` found along ``loc`` (mapping keys compared as text, list indices as ints)."""
    node = root
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            nxt = None
            for key, value in node.value:
                if isinstance(key, yaml.ScalarNode) and key.value == str(part):
                    nxt = value
                    break
            if nxt is None:
                return node
            node = nxt
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
            node = node.value[part]
        else:
            return node
    return node


def line_suffix(root: Optional[yaml.Node], loc: Loc) -> str:
    """`` (line N)`` for the node at ``loc``, or ``""`` when there is no node tree."""
    node = node_at(root, loc)
    return f" (line {node.start_mark.line + 1})" if node is not None else ""
