"""A spec as a TOML document: any of its numbers set by dotted path, then read by the one reader.

A study varies "any number of the spec by its TOML path" (``links.follower.flexural_stiffness_nm2``,
``joints.mass_b_kg``, ``damping.mass_proportional_1_per_s``, ``sensors.follower_gauge_fraction``,
``controller.kp_nm_per_sector``, ...).  Rather than a second list of what may be varied, the
parsed document is changed at the path and written back as TOML text, and that text is read by
:func:`twin.loop.configuration.load_configuration` like any spec file: every number the spec's readers
know is reachable, and every changed value is checked by the same code and messages.

The rig profile (``hil/profiles/*.toml``: drive friction, torque gain, gauge noise) is not part
of a spec: the plants of the step experiment (ERLS, Exudyn) have no drive model, so its fields
are refused with a note saying so.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from model_builder.errors import SpecError
from twin.loop.configuration import Configuration, load_configuration

Number = int | float
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")
# Tables of a rig profile (hil/rig_profile.py), named in the refusal of their fields.
PROFILE_TABLES = ("plant", "stiffness", "masses", "drive", "gauges")


def number_at(document: Mapping[str, Any], path: str) -> Number:
    """The number at dotted ``path`` of a parsed TOML document.

    Raises
    ------
    SpecError
        Naming ``path`` when it leads nowhere or to something that is not a number.
    """
    node: Any = document
    parts = path.split(".")
    for depth, key in enumerate(parts):
        if not isinstance(node, Mapping) or key not in node:
            where = ".".join(parts[:depth]) or "the top level"
            raise SpecError(path, f"expected the path of a number of the spec, got no "
                            f"{key!r} in {where}{_hint(document, parts)}")
        node = node[key]
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        kind = "table" if isinstance(node, Mapping) else type(node).__name__
        raise SpecError(path, f"expected the path of a number, got a {kind} ({node!r:.60})")
    return node


def _hint(document: Mapping[str, Any], parts: list[str]) -> str:
    if parts[0] in PROFILE_TABLES:
        return (f" ([{parts[0]}] is a rig-profile table, hil/profiles/*.toml: the step "
                "experiment's plants have no drive friction, torque gain or gauge noise)")
    if parts[0] in ("controller", "signals") and parts[0] not in document:
        return (f" (this spec takes its [{parts[0]}] table from the prototype: copy the table "
                "into the spec to vary it)")
    return ""


def with_numbers(document: Mapping[str, Any], values: Mapping[str, Number]) -> dict[str, Any]:
    """A deep copy of ``document`` with the number at each dotted path replaced.

    Every path must already hold a number (:func:`number_at`).
    """
    out = copy.deepcopy(dict(document))
    for path, value in values.items():
        number_at(out, path)
        *tables, key = path.split(".")
        node = out
        for name in tables:
            node = node[name]
        node[key] = value
    return out


def toml_text(document: Mapping[str, Any]) -> str:
    """The TOML text of a parsed document (tables, strings, numbers, booleans, arrays).

    ``tomllib.loads(toml_text(d)) == d`` for every document :mod:`tomllib` makes without dates.
    Comments of the original file are not kept.
    """
    lines: list[str] = []
    _table(document, [], lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _table(table: Mapping[str, Any], prefix: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
    tables = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    if prefix and (scalars or not tables):
        lines += ["", f"[{'.'.join(_key(k) for k in prefix)}]"]
    lines += [f"{_key(k)} = {_value(v)}" for k, v in scalars.items()]
    for key, sub in tables.items():
        _table(sub, [*prefix, key], lines)


def _key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key, ensure_ascii=False)


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in value.items()) + "}"
    raise SpecError("<document>", f"expected TOML strings, numbers, booleans, arrays or "
                    f"tables, got {type(value).__name__} {value!r}")


def configuration_from_text(text: str, source: str = "<spec text>") -> Configuration:
    """Read a spec's TOML ``text`` with :func:`~twin.loop.configuration.load_configuration`.

    The text is written to a private temporary file for the reader.

    Raises
    ------
    SpecError
        Naming the field and the problem, with ``source`` as the file.
    """
    with tempfile.TemporaryDirectory(prefix="twin-spec-") as folder:
        path = Path(folder) / "spec.toml"
        path.write_text(text, encoding="utf-8")
        try:
            return load_configuration(path)
        except SpecError as exc:
            raise SpecError(exc.field, exc.problem, source) from None
