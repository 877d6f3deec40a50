"""Strict JSON for everything the twin writes: NaN and infinities become null."""

from __future__ import annotations

import json
import math
from typing import Any


def strict(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (recursively, tuples -> lists)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict(v) for v in value]
    return value


def dumps(value: Any, **kwargs) -> str:
    """``json.dumps`` that refuses NaN after replacing it by null."""
    return json.dumps(strict(value), allow_nan=False, **kwargs)
