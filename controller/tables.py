"""Typed, checked access to one top-level TOML table of a spec file (``[controller]``, ``[signals]``).

The linkage loader (:mod:`model_builder.spec`) accepts these tables and leaves them to the
packages that own them.  Each owner reads its table here, once, at the boundary: every field is
required, unknown fields are refused, and a wrong value raises
:class:`~model_builder.errors.SpecError` naming the dotted field, e.g.
``controller.kp_nm_per_sector``.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from model_builder.errors import SpecError
from model_builder.spec import DEFAULT_SPEC_PATH


def read_table(name: str, path: str | Path | None = None, *, fallback: bool = False
               ) -> tuple[dict[str, Any], str]:
    """The top-level table ``name`` of the TOML file ``path`` and the file it came from.

    Parameters
    ----------
    name : str
        Table name, e.g. ``"controller"``.
    path : str or Path, optional
        A linkage spec or a file holding only this table; default: the prototype spec.
    fallback : bool
        When the file has no such table, read the prototype spec's instead of raising.

    Raises
    ------
    SpecError
        If the file cannot be read or parsed, or lacks the table (and ``fallback`` is false).
    """
    path = Path(path) if path is not None else DEFAULT_SPEC_PATH
    source = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SpecError("<file>", f"cannot read the file ({exc.strerror})", source) from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError("<file>", f"not valid TOML ({exc})", source) from None
    table = data.get(name)
    if table is None:
        if fallback and path != DEFAULT_SPEC_PATH:
            return read_table(name, DEFAULT_SPEC_PATH)
        raise SpecError(name, "is missing (expected a table)", source)
    if not isinstance(table, dict):
        raise SpecError(name, f"expected a table, got {type(table).__name__}", source)
    return table, source


class TableReader:
    """Checked field access to one table; ``prefix`` names it in error messages."""

    def __init__(self, table: dict[str, Any], prefix: str, source: str) -> None:
        self.table = table
        self.prefix = prefix
        self.source = source

    def error(self, key: str, problem: str) -> SpecError:
        return SpecError(f"{self.prefix}.{key}", problem, self.source)

    def only(self, allowed: list[str]) -> None:
        """Refuse fields not in ``allowed``."""
        for key in self.table:
            if key not in allowed:
                raise self.error(key, f"unknown field (expected one of: {', '.join(allowed)})")

    def _get(self, key: str) -> Any:
        if key not in self.table:
            raise self.error(key, "is missing")
        return self.table[key]

    def number(self, key: str, *, minimum: float | None = None, positive: bool = False
               ) -> float:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.error(key, f"expected a finite number, got {type(v).__name__} {v!r}")
        if positive and v <= 0.0:
            raise self.error(key, f"expected a positive number, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"expected a number >= {minimum:g}, got {v!r}")
        return float(v)

    def integer(self, key: str, *, minimum: int | None = None) -> int:
        v = self._get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {type(v).__name__} {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"expected an integer >= {minimum}, got {v!r}")
        return v

    def sign(self, key: str) -> int:
        v = self._get(key)
        if isinstance(v, bool) or v not in (1, -1):
            raise self.error(key, f"expected +1 or -1, got {v!r}")
        return int(v)

    def choice(self, key: str, allowed: tuple[str, ...]) -> str:
        v = self._get(key)
        if not isinstance(v, str) or v not in allowed:
            raise self.error(key, f"expected one of {', '.join(map(repr, allowed))}, got {v!r}")
        return v
