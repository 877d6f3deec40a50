"""Torque programmes from a file: the format ``twin simulate --torque-file`` reads.

Format (CSV, UTF-8, a spreadsheet's BOM tolerated):

* lines starting with ``#`` and blank lines are ignored;
* the first other line is the header; it must name a time column ``t_s`` and a torque column
  ``torque_nm`` (``t`` and ``torque`` are accepted too), in any order, other columns ignored;
  spaces around names and values are ignored;
* every further line gives a time (s, >= 0, strictly increasing) and a torque (N m, finite)
  *added to the holding torque* of the static equilibrium the run starts from;
* between rows the torque is interpolated linearly; after the last row its value is held (the
  command says so when the run is longer than the file).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model_builder.errors import ArgumentError

TIME_COLUMNS = ("t_s", "t")
TORQUE_COLUMNS = ("torque_nm", "torque")


@dataclass(frozen=True, eq=False)
class TorqueTable:
    """Extra torque (N m) against time (s), linearly interpolated, last value held."""

    t_s: np.ndarray
    torque_nm: np.ndarray
    source: str

    @property
    def end_s(self) -> float:
        return float(self.t_s[-1])

    def __call__(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t_s, self.torque_nm))


def read_torque_file(path: Path, argument: str = "--torque-file") -> TorqueTable:
    """Read and check a torque file (see the module docstring).

    Raises
    ------
    ArgumentError
        Naming ``argument``, the file, and the line at fault.
    """
    where = f"{argument} {path}"
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ArgumentError(where, f"cannot read the file ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ArgumentError(where, f"expected UTF-8 text, got undecodable bytes at offset "
                            f"{exc.start} (is it a binary file?)") from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise ArgumentError(where, "expected a header line and at least one row, got no data")
    header_no, header_line = lines[0]
    header = [c.strip() for c in next(csv.reader(io.StringIO(header_line)))]
    t_col = _column(header, TIME_COLUMNS, where, header_no)
    tau_col = _column(header, TORQUE_COLUMNS, where, header_no)
    times, torques = [], []
    for n, line in lines[1:]:
        cells = [c.strip() for c in next(csv.reader(io.StringIO(line)))]
        try:
            t, tau = float(cells[t_col]), float(cells[tau_col])
        except (IndexError, ValueError):
            raise ArgumentError(where, f"line {n}: expected numbers in columns "
                                f"{header[t_col]!r} and {header[tau_col]!r}, got {line.strip()!r}"
                                ) from None
        if not (math.isfinite(t) and math.isfinite(tau)):
            raise ArgumentError(where, f"line {n}: expected finite numbers, got {line.strip()!r}")
        if t < 0.0 or (times and t <= times[-1]):
            raise ArgumentError(where, f"line {n}: expected times >= 0 and strictly "
                                f"increasing, got t = {t:g} s after {times[-1] if times else 0:g}")
        times.append(t)
        torques.append(tau)
    if not times:
        raise ArgumentError(where, "expected at least one row after the header, got none")
    return TorqueTable(np.array(times), np.array(torques), str(path))


def _column(header: list[str], names: tuple[str, ...], where: str, line_no: int) -> int:
    for name in names:
        if name in header:
            return header.index(name)
    raise ArgumentError(where, f"line {line_no}: expected a header naming a column "
                        f"{' or '.join(map(repr, names))}, got {header!r}")
