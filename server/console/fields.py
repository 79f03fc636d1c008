"""Where a study's field is in its YAML text, so the console shows each validation problem at its line."""

from __future__ import annotations

import re

import yaml

_LINE = re.compile(r"^line (\d+), column \d+$")
_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def field_line(text: str, path: str) -> int | None:
    """The 1-based line of the field ``path`` (``teleop.trials[2].goal``), or of its nearest parent that exists.

    A malformed file's problem already names its line (``line 4, column 7``); ``<study>`` and the like have none.
    """
    found = _LINE.match(path)
    if found:
        return int(found[1])
    try:
        node = yaml.compose(text)
    except (yaml.YAMLError, RecursionError):
        return None
    line = None
    for name, index in _PART.findall(path):
        if node is None or path.startswith("<"):
            break
        child = None
        if name and isinstance(node, yaml.MappingNode):
            child = next((v for k, v in node.value if isinstance(k, yaml.ScalarNode) and k.value == name), None)
            key = next((k for k, _ in node.value if isinstance(k, yaml.ScalarNode) and k.value == name), None)
            line = key.start_mark.line + 1 if key is not None else line
        elif index and isinstance(node, yaml.SequenceNode) and int(index) < len(node.value):
            child = node.value[int(index)]
            line = child.start_mark.line + 1
        if child is None:
            break
        node = child
    return line
