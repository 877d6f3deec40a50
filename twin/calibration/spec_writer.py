"""The calibrated spec: the base spec's TOML text with only the fitted numbers changed.

The text is edited, not re-serialised, so the file keeps its comments, order and layout: on
the line of each fitted key (in its table) the value is replaced and a comment gives the old
value, after the line's own comment.  A fitted key that the file does not hold (a spec without
the optional ``[motor]`` table) is added to its table, or the table is appended.  The result is
checked: parsed, it must equal the base document with the new numbers
(:func:`twin.studies.document.with_numbers`), and it must load as a configuration.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from typing import Any

from model_builder.errors import SpecError
from twin.studies.document import configuration_from_text, with_numbers

_HEADER = re.compile(r"^\s*\[(?P<name>[^\[\]]+)\]\s*(#.*)?$")
_NUMBER = r"[+-]?(?:\d[\d_]*)(?:\.[\d_]*)?(?:[eE][+-]?\d+)?|[+-]?\.\d+(?:[eE][+-]?\d+)?"
SIGNIFICANT_DIGITS = 6


def number_text(value: float) -> str:
    """A TOML float with :data:`SIGNIFICANT_DIGITS` significant digits (always a float)."""
    text = f"{value:.{SIGNIFICANT_DIGITS}g}"
    return text if any(c in text for c in ".en") else text + ".0"


def _key_line(key: str) -> re.Pattern:
    return re.compile(rf"^(?P<lead>\s*{re.escape(key)}\s*=\s*)(?P<value>{_NUMBER})"
                      rf"(?P<gap>\s*)(?P<comment>#.*)?$")


def edited_spec_text(text: str, values: Mapping[str, float], note: str = "twin calibrate"
                     ) -> str:
    """``text`` (a spec's TOML) with the number at each dotted path replaced by ``values``.

    Each changed line ends ``# ...; was OLD (note)``.

    Raises
    ------
    SpecError
        If the edited text does not parse back to the base document with the new numbers.
    """
    lines = text.splitlines()
    rounded = {path: float(number_text(v)) for path, v in values.items()}
    for path, value in rounded.items():
        table, key = path.rsplit(".", 1)
        lines = _set_number(lines, table, key, value, note)
    out = "\n".join(lines) + "\n"
    expected = with_numbers(_with_paths(tomllib.loads(text), rounded), rounded)
    try:
        parsed = tomllib.loads(out)
    except tomllib.TOMLDecodeError:
        parsed = None
    if parsed != expected:
        raise SpecError("<calibrated spec>", "the edited text does not parse back to the base "
                        "spec with the calibrated numbers (an unusual layout of a fitted key?)")
    return out


def _with_paths(document: dict[str, Any], values: Mapping[str, float]) -> dict[str, Any]:
    """``document`` with every path of ``values`` present (0.0 where missing)."""
    for path in values:
        *tables, key = path.split(".")
        node = document
        for name in tables:
            node = node.setdefault(name, {})
        node.setdefault(key, 0.0)
    return document


def _set_number(lines: list[str], table: str, key: str, value: float, note: str) -> list[str]:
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
            new = f"{m['lead']}{number_text(value)}"
            lines = list(lines)
            lines[i] = f"{new.ljust(max(width, len(new) + 1))}# {tail}"
            return lines
    lines = list(lines)
    added = f"{key} = {number_text(value)}  # added ({note}); the spec had no value"
    if current == table and end_of_table is None:
        end_of_table = len(lines)
    if end_of_table is not None:
        while end_of_table > 0 and not lines[end_of_table - 1].strip():
            end_of_table -= 1
        lines.insert(end_of_table, added)
        return lines
    return [*lines, "", f"[{table}]", added]


def checked_spec_text(text: str, values: Mapping[str, float], note: str) -> str:
    """:func:`edited_spec_text`, also read as a whole configuration (every table checked)."""
    out = edited_spec_text(text, values, note)
    configuration_from_text(out, "<calibrated spec>")
    return out
