"""Editing a recipe's TOML text in place: a phrase turned into ``[[group]]`` tables, and a group's
keys set, everything else (comments, other keys, other groups) kept as written.

Pure text in, text out; :mod:`crowdgen.studio.project` checks that the result expands to the
characters it should before anything is written.
"""
from __future__ import annotations

import math
import re
import tomllib

from crowdgen.errors import CrowdgenError

_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\-\" ]+?)\s*\]\]?")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=")


def toml_value(value) -> str:
    """A TOML literal of a str, bool, finite number, or a dict of them (an inline table, keys quoted)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise CrowdgenError(f"cannot write {value!r} into a recipe")
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, dict):
        inner = ", ".join(f"{toml_value(str(k))} = {toml_value(v)}" for k, v in value.items())
        return "{ " + inner + " }" if inner else "{}"
    raise CrowdgenError(f"cannot write a {type(value).__name__} into a recipe")


def group_table(keys: dict) -> str:
    """A ``[[group]]`` table with ``keys`` in order."""
    return "[[group]]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in keys.items())


def _tables(lines: list[str]) -> list[tuple[int, str]]:
    """(line index, table name) of every table header."""
    out = []
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if m and not _KEY.match(line):
            out.append((i, m.group(1).replace('"', "")))
    return out


def phrase_to_groups(text: str, scene: str, groups: list[dict]) -> str:
    """The recipe with its ``phrase = …`` line replaced by ``scene = …`` (unless a scene key is there)
    and the phrase's groups written as ``[[group]]`` tables ahead of any existing ones."""
    lines = text.splitlines(keepends=True)
    phrase = [i for i, line in enumerate(lines) if (m := _KEY.match(line)) and m.group(1) == "phrase"
              and not _tables(lines[:i])]
    if len(phrase) != 1:
        raise CrowdgenError("the recipe's phrase is not one 'phrase = \"…\"' line at the top; "
                            "write its groups as [[group]] tables to edit it in the studio")
    has_scene = any((m := _KEY.match(line)) and m.group(1) == "scene" for line in lines[: _first_table(lines)])
    lines[phrase[0]] = "" if has_scene else f"scene = {toml_value(scene)}\n"
    at = _first_table(lines)
    block = "".join("\n" + group_table(g) for g in groups)
    if at < len(lines):
        block += "\n"
    if at and not lines[at - 1].endswith("\n"):
        lines[at - 1] += "\n"
    return "".join(lines[:at]) + block.lstrip("\n" if at == 0 else "") + "".join(lines[at:])


def _first_table(lines: list[str]) -> int:
    tables = _tables(lines)
    return tables[0][0] if tables else len(lines)


def set_group_keys(text: str, index: int, keys: dict) -> str:
    """The recipe with keys of its ``index``-th ``[[group]]`` table set (a key's line replaced, or
    added after the table's last key). A key written over several lines or as a sub-table is refused."""
    lines = text.splitlines(keepends=True)
    tables = _tables(lines)
    groups = [k for k, (_, name) in enumerate(tables) if name == "group" and "[[" in lines[tables[k][0]]]
    if index >= len(groups):
        raise CrowdgenError(f"the recipe has no [[group]] table number {index + 1}")
    k = groups[index]
    start = tables[k][0] + 1
    end = tables[k + 1][0] if k + 1 < len(tables) else len(lines)
    for _, name in tables[k + 1:]:
        if name.startswith("group.") and any(name == f"group.{key}" for key in keys):
            raise CrowdgenError(f"group {index + 1}: [{name}] is a sub-table; write it as a key = {{ … }} line "
                                "to edit it in the studio")
        if not name.startswith("group."):
            break
    last = start - 1
    for key, value in keys.items():
        line = f"{key} = {toml_value(value)}\n"
        found = [i for i in range(start, end) if (m := _KEY.match(lines[i])) and m.group(1).strip('"') == key]
        if found:
            i = found[0]
            try:
                tomllib.loads(lines[i])
            except tomllib.TOMLDecodeError:
                raise CrowdgenError(f"group {index + 1}: the value of {key!r} spans several lines; write it on "
                                    "one line to edit it in the studio") from None
            lines[i] = line
            continue
        keyed = [i for i in range(start, end) if _KEY.match(lines[i])]
        last = keyed[-1] if keyed else start - 1
        if not lines[last].endswith("\n"):
            lines[last] += "\n"
        lines.insert(last + 1, line)
        end += 1
    return "".join(lines)
