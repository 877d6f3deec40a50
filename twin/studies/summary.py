"""Statistics of a study's rows: the spread of each feature and its sensitivity to each parameter.

The sensitivity is the elasticity d ln(feature) / d ln(parameter) of a straight-line fit over
the runs that completed (slope times mean parameter over mean feature): 0.5 for a frequency
that scales as sqrt(EJ), -0.5 for one that scales as 1/sqrt(m).  It is the local, linear summary
of the scatter figures; a feature that is not monotonic in a parameter has no useful elasticity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pyarrow as pa

from twin.studies.task import FEATURES


def ok_rows(table: pa.Table) -> pa.Table:
    """The rows whose run completed (status ``"ok"``)."""
    status = np.array(table.column("status").to_pylist(), dtype=object)
    return table.take(pa.array(np.flatnonzero(status == "ok")))


def column(table: pa.Table, name: str) -> np.ndarray:
    """A numeric column as floats (missing as NaN)."""
    return np.array([math.nan if v is None else v for v in table.column(name).to_pylist()],
                    dtype=float)


def feature_spread(table: pa.Table, features: Sequence[str] = FEATURES) -> dict[str, dict]:
    """Per feature over the completed runs: how many are finite, min, median, max."""
    rows = ok_rows(table)
    out = {}
    for name in features:
        v = column(rows, name)
        v = v[np.isfinite(v)]
        out[name] = ({"n": int(v.size), "min": float(v.min()), "median": float(np.median(v)),
                      "max": float(v.max())} if v.size else {"n": 0, "min": math.nan,
                                                            "median": math.nan, "max": math.nan})
    return out


def elasticities(table: pa.Table, parameters: Sequence[str],
                 features: Sequence[str] = FEATURES) -> dict[str, dict[str, float]]:
    """parameter -> feature -> d ln(feature) / d ln(parameter) (NaN where it cannot be fitted:
    fewer than 3 finite points, a parameter that does not vary, a zero mean)."""
    rows = ok_rows(table)
    out: dict[str, dict[str, float]] = {}
    for p in parameters:
        x = column(rows, p)
        out[p] = {}
        for name in features:
            y = column(rows, name)
            sel = np.isfinite(x) & np.isfinite(y)
            if sel.sum() < 3 or np.ptp(x[sel]) == 0.0 or np.mean(y[sel]) == 0.0:
                out[p][name] = math.nan
                continue
            slope = np.polyfit(x[sel], y[sel], 1)[0]
            out[p][name] = float(slope * np.mean(x[sel]) / np.mean(y[sel]))
    return out


def status_counts(table: pa.Table) -> dict[str, int]:
    """How many rows have each status."""
    values = table.column("status").to_pylist()
    return {s: values.count(s) for s in ("ok", "failed", "error")}
