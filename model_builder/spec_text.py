"""A spec's TOML text edited in place, and its identity.

A spec that differs from another by a few numbers -- the calibrated spec of ``twin calibrate``,
the emulated rig's spec (its profile's changes on its base spec) -- is written as the base
file's *text* with only those numbers changed, so it keeps the base's comments, order and
layout: on the line of each changed key (in its table) the value is replaced and a comment
gives the old value, after the line's own comment.  A key the file does not hold (a spec
without the optional ``[motor]`` table) is added to its table, or the table is appended.  The
result is checked: parsed, it must equal the base document with the new numbers.

A spec's identity is the SHA-256 of its text (:func:`text_sha256`): what ``twin run`` reports
for the spec the twin ran and the spec the emulated rig played.
"""

from __future__ import annotations

import copy
import hashlib
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from model_builder.errors import SpecError

LINKAGES_DIR = Path(__file__).parent / "linkages"
"""The built-in specs (TOML texts)."""
DEFAULT_SPEC_PATH = LINKAGES_DIR / "trevisani2003.toml"
"""The paper's prototype: every command's default ``--spec``."""

_HEADER = re.compile(r"^\s*\[(?P<name>[^\[\]]+)\]\s*(#.*)?$")
_NUMBER = r"[+-]?(?:\d[\d_]*)(?:\.[\d_]*)?(?:[eE][+-]?\d+)?|[+-]?\.\d+(?:[eE][+-]?\d+)?"
SIGNIFICANT_DIGITS = 6
"""Digits of a calibrated number (its uncertainty is far larger than 1e-6 of it)."""


def text_sha256(text: str) -> str:
    """SHA-256 of a text's UTF-8 bytes (64 hex digits): the identity of a spec."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def number_text(value: float, digits: int | None = SIGNIFICANT_DIGITS) -> str:
    """A TOML float with ``digits`` significant digits (None: the shortest text that reads back
    as exactly ``value``); always a float."""
    text = repr(float(value)) if digits is None else f"{value:.{digits}g}"
    return text if any(c in text for c in ".en") else text + ".0"


def _key_line(key: str) -> re.Pattern:
    return re.compile(rf"^(?P<lead>\s*{re.escape(key)}\s*=\s*)(?P<value>{_NUMBER})"
                      rf"(?P<gap>\s*)(?P<comment>#.*)?$")


def edited_spec_text(text: str, values: Mapping[str, float], note: str,
                     digits: int | None = SIGNIFICANT_DIGITS) -> str:
    """``text`` (a spec's TOML) with the number at each dotted path replaced by ``values``.

    Each changed line ends ``# ...; was OLD (note)``; numbers are written with ``digits``
    significant digits (None: exactly).

    Raises
    ------
    SpecError
        If the edited text does not parse back to the base document with the new numbers.
    """
    lines = text.splitlines()
    written = {path: float(number_text(v, digits)) for path, v in values.items()}
    for path, value in written.items():
        table, key = path.rsplit(".", 1)
        lines = _set_number(lines, table, key, number_text(value, digits), note)
    out = "\n".join(lines) + "\n"
    expected = _with_values(tomllib.loads(text), written)
    try:
        parsed = tomllib.loads(out)
    except tomllib.TOMLDecodeError:
        parsed = None
    if parsed != expected:
        raise SpecError("<edited spec>", "the edited text does not parse back to the base "
                        "spec with the new numbers (an unusual layout of a changed key?)")
    return out


def _with_values(document: dict[str, Any], values: Mapping[str, float]) -> dict[str, Any]:
    """A deep copy of ``document`` with each path of ``values`` set (tables created)."""
    out = copy.deepcopy(document)
    for path, value in values.items():
        *tables, key = path.split(".")
        node = out
        for name in tables:
            node = node.setdefault(name, {})
        node[key] = value
    return out


def _set_number(lines: list[str], table: str, key: str, value: str, note: str) -> list[str]:
    pattern = _key_line(key)
    current = ""
    end_of_table = None
    for i, line in enumerate(lines):
        header = _HEADER.match(line)
        if header:
            if current == table:
                end_of_table = i
                break
            current = header["name"].strip()
            continue
        if current != table:
            continue
        m = pattern.match(line)
        if m:
            old = m["value"]
            comment = (m["comment"] or "").lstrip("#").strip()
            tail = f"{comment}; was {old} ({note})" if comment else f"was {old} ({note})"
            width = len(m["lead"]) + len(m["value"]) + len(m["gap"] or "")
            new = f"{m['lead']}{value}"
            lines = list(lines)
            lines[i] = f"{new.ljust(max(width, len(new) + 1))}# {tail}"
            return lines
    lines = list(lines)
    added = f"{key} = {value}  # added ({note}); the spec had no value"
    if current == table and end_of_table is None:
        end_of_table = len(lines)
    if end_of_table is not None:
        while end_of_table > 0 and not lines[end_of_table - 1].strip():
            end_of_table -= 1
        lines.insert(end_of_table, added)
        return lines
    return [*lines, "", f"[{table}]", added]
