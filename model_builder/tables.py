"""The one reader of the project's TOML files: typed, checked field access with field-named errors.

Every table of every file (the linkage spec, its ``[controller]`` and ``[signals]`` tables, a rig
profile, a study) is read through :class:`TableReader`, once, at the boundary: every field is
required unless a default is given, unknown fields are refused (a typo must not be silently
ignored), and a wrong value raises :class:`~model_builder.errors.SpecError` naming the dotted
field and saying "expected ..., got ...".

Defaults have one source, the built-in spec (``model_builder/linkages/trevisani2003.toml``):
a dataclass declares each field of its table with :func:`table_field` (how it is read and
checked, no default value), :func:`read_table` reads them all, and a field the file leaves out
is read from the reader's ``defaults``, the same table of the built-in spec.  A new field is
declared once in its dataclass and given its value, with the reason, in the built-in spec.

Why not msgspec or pydantic: both would validate types, but the checks that matter here are
physical (a positive length, a fraction, three element counts, +1/-1), the messages must name the
dotted TOML path in this project's words, and the tables are small; a ~100-line reader keeps the
messages exactly as the tests and the users see them, with no model classes duplicated as
schema classes.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import field, fields
from pathlib import Path
from typing import Any

from model_builder.errors import SpecError

_MISSING = object()
_TABLE_FIELD = "table_field"


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Parse the TOML file ``path``; returns the tables and the file's name (for messages).

    Raises
    ------
    SpecError
        If the file cannot be read, is not UTF-8 text, or is not valid TOML.
    """
    path = Path(path)
    source = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SpecError("<file>", f"cannot read the file ({exc.strerror})", source) from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SpecError("<file>", f"expected UTF-8 text, got undecodable bytes at offset "
                        f"{exc.start} (is it a binary file?)", source) from None
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise SpecError("<file>", f"not valid TOML ({exc})", source) from None


class TableReader:
    """Checked access to the fields of one (possibly nested) table.

    Parameters
    ----------
    table : dict
        The parsed table.
    prefix : str
        Its dotted name in the file ("" for the top level), used in every message.
    source : str
        The file it came from.
    defaults : TableReader, optional
        Where :meth:`read` finds a field this table leaves out (the built-in spec's table).
    """

    def __init__(self, table: Any, prefix: str, source: str,
                 defaults: TableReader | None = None) -> None:
        if not isinstance(table, dict):
            raise SpecError(prefix or "<file>",
                            f"expected a table, got {type(table).__name__}", source)
        self.table = table
        self.prefix = prefix
        self.source = source
        self.defaults = defaults

    def read(self, method: str, key: str, **checks: Any) -> Any:
        """``key`` read by the method named ``method`` with ``checks``, from this table or,
        when it is left out here, from :attr:`defaults` (whose messages then name its file)."""
        owner = self if key in self.table or self.defaults is None else self.defaults
        return getattr(owner, method)(key, **checks)

    def name(self, key: str) -> str:
        """The dotted name of ``key`` in this table."""
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, problem: str) -> SpecError:
        return SpecError(self.name(key), problem, self.source)

    def only(self, allowed: list[str] | tuple[str, ...]) -> None:
        """Refuse fields not in ``allowed``."""
        for key in self.table:
            if key not in allowed:
                raise self.error(key, f"unknown field (expected one of: {', '.join(allowed)})")

    def has(self, key: str) -> bool:
        return key in self.table

    def sub(self, key: str, allowed: list[str] | tuple[str, ...] | None = None) -> TableReader:
        """The reader of the sub-table ``key`` (refusing fields not in ``allowed`` if given)."""
        reader = TableReader(self._get(key), self.name(key), self.source)
        if allowed is not None:
            reader.only(allowed)
        return reader

    def _get(self, key: str, default: Any = _MISSING) -> Any:
        if key not in self.table:
            if default is not _MISSING:
                return default
            raise self.error(key, "is missing")
        return self.table[key]

    def value(self, key: str, kind: type, default: Any = _MISSING) -> Any:
        """A value of exactly type ``kind`` (bool is not an int)."""
        v = self._get(key, default)
        if v is default and default is not _MISSING:
            return v
        if (kind is int and isinstance(v, bool)) or not isinstance(v, kind):
            raise self.error(key, f"expected {kind.__name__}, got {type(v).__name__} {v!r}")
        return v

    def number(self, key: str, *, minimum: float | None = None, maximum: float | None = None,
               positive: bool = False, default: Any = _MISSING) -> float:
        """A finite number, optionally > 0 or within [minimum, maximum]."""
        v = self._get(key, default)
        if v is default and default is not _MISSING:
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"expected a finite number, got {type(v).__name__} {v!r}")
        if positive and v <= 0.0:
            raise self.error(key, f"expected a positive number, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"expected a number >= {minimum:g}, got {v!r}")
        if maximum is not None and v > maximum:
            raise self.error(key, f"expected a number <= {maximum:g}, got {v!r}")
        return float(v)

    def fraction(self, key: str) -> float:
        """A number in [0, 1]."""
        v = self.number(key)
        if not 0.0 <= v <= 1.0:
            raise self.error(key, f"expected a fraction in [0, 1], got {v!r}")
        return v

    def integer(self, key: str, *, minimum: int | None = None, maximum: int | None = None,
                default: Any = _MISSING) -> int:
        v = self._get(key, default)
        if v is default and default is not _MISSING:
            return v
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {type(v).__name__} {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"expected an integer >= {minimum}, got {v!r}")
        if maximum is not None and v > maximum:
            raise self.error(key, f"expected an integer <= {maximum}, got {v!r}")
        return v

    def sign(self, key: str) -> int:
        """+1 or -1."""
        v = self._get(key)
        if isinstance(v, bool) or v not in (1, -1):
            raise self.error(key, f"expected +1 or -1, got {v!r}")
        return int(v)

    def choice(self, key: str, allowed: tuple[str, ...], default: Any = _MISSING) -> str:
        v = self._get(key, default)
        if v is default and default is not _MISSING:
            return v
        if not isinstance(v, str) or v not in allowed:
            raise self.error(key, f"expected one of {', '.join(map(repr, allowed))}, got {v!r}")
        return v

    def numbers(self, key: str, count: int, meaning: str, *, integer: bool = False,
                minimum: float | None = None, maximum: float | None = None,
                positive: bool = False) -> tuple:
        """A list of ``count`` numbers (``integer``: whole numbers) within the bounds, as a
        tuple; ``meaning`` names its entries in the message."""
        v = self._get(key)
        kind = "whole numbers" if integer else "numbers"
        bounds = (" > 0" if positive
                  else f" in [{minimum:g}, {maximum:g}]" if None not in (minimum, maximum)
                  else f" >= {minimum:g}" if minimum is not None
                  else f" <= {maximum:g}" if maximum is not None else "")
        ok = isinstance(v, list) and len(v) == count and all(
            (isinstance(n, int) if integer else isinstance(n, (int, float)))
            and not isinstance(n, bool) and math.isfinite(n)
            and not (positive and n <= 0) and not (minimum is not None and n < minimum)
            and not (maximum is not None and n > maximum) for n in v)
        if not ok:
            raise self.error(key, f"expected {count} {kind}{bounds} ({meaning}), got {v!r}")
        return tuple(int(n) if integer else float(n) for n in v)

    def mesh(self, key: str) -> tuple[int, int, int]:
        """Three element counts >= 1 (crank, coupler, follower)."""
        v = self._get(key)
        if (not isinstance(v, list) or len(v) != 3
                or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in v)):
            raise self.error(key, "expected three element counts >= 1 (crank, coupler, "
                             f"follower), got {v!r}")
        return (v[0], v[1], v[2])


def table_field(method: str = "number", *, key: str | None = None, **checks: Any) -> Any:
    """Declare a dataclass field read from its TOML table by ``TableReader.<method>`` with
    ``checks``, under ``key`` (default: the field's name); it has no default value in code:
    the built-in spec holds it."""
    return field(metadata={_TABLE_FIELD: (method, key, checks)})


def table_keys(cls: type) -> dict[str, str]:
    """TOML key -> field name of the fields of dataclass ``cls`` declared with
    :func:`table_field`."""
    return {f.metadata[_TABLE_FIELD][1] or f.name: f.name
            for f in fields(cls) if _TABLE_FIELD in f.metadata}


def read_table(cls: type, reader: TableReader, *, also: tuple[str, ...] = (),
               **values: Any) -> Any:
    """An instance of dataclass ``cls`` with every :func:`table_field` read from ``reader``
    (left-out fields from its defaults); fields other than the declared ones and ``also``
    (sub-tables read elsewhere) are refused; ``values`` give the fields not read from a file."""
    reader.only([*table_keys(cls), *also])
    for f in fields(cls):
        if _TABLE_FIELD in f.metadata:
            method, key, checks = f.metadata[_TABLE_FIELD]
            values[f.name] = reader.read(method, key or f.name, **checks)
    return cls(**values)
