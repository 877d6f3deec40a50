"""The folder of a resumable study: results streamed to Parquet part files that survive a crash.

A study's ``--out`` folder is stable (not :class:`twin.loop.outputs.OutputDir`'s hidden folder renamed
at the end, which a killed study would lose): every file in it is written whole under a hidden
temporary name and renamed into place, so at any instant it holds only complete files::

    DIR/study.json          the plan's hash, the study's name, the spec's hash (written first)
    DIR/study.toml          the study file as run;  DIR/spec.toml  the base spec's text
    DIR/parts/part-*.parquet   one per finished task (a batch of rows), never rewritten
    DIR/results.parquet     every row, one per run, sorted by run id (rewritten at the end)
    DIR/figures/*.png, DIR/summary.json   rewritten at the end of each invocation

A killed client loses at most the tasks in flight; a re-run of the same study (same plan hash)
reads the run ids of the parts and runs only the missing ones.  A folder holding another plan is
refused.  One invocation at a time writes to a folder (an exclusive lock on ``DIR/.lock``).
"""

from __future__ import annotations

import fcntl
import json
import os
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from model_builder.errors import ArgumentError
from twin.loop.jsonio import dumps
from twin.loop.outputs import check_output_dir
from twin.studies.plan import Study
from twin.studies.task import BOOL_COLUMNS, FLOAT_COLUMNS, STRING_COLUMNS

MANIFEST = "study.json"


def result_schema(parameter_paths: Sequence[str], metadata: dict[str, str] | None = None
                  ) -> pa.Schema:
    """The columns of a result row: id, seed, spec hash, one float per parameter, results."""
    fields = [pa.field("run_id", pa.int64()), pa.field("seed", pa.int64()),
              pa.field("spec_sha256", pa.string())]
    fields += [pa.field(p, pa.float64()) for p in parameter_paths]
    fields += [pa.field(c, pa.string()) for c in STRING_COLUMNS]
    fields += [pa.field(c, pa.float64()) for c in FLOAT_COLUMNS]
    fields += [pa.field(c, pa.bool_()) for c in BOOL_COLUMNS]
    return pa.schema(fields, metadata=metadata)


def atomic_write(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole: a hidden temporary file, synced, renamed into place."""
    tmp = path.parent / f".tmp-{uuid.uuid4().hex}{path.suffix}"
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def unique_rows(table: pa.Table) -> pa.Table:
    """One row per run id (the first written), sorted by run id."""
    ids = table.column("run_id").to_numpy()
    _, first = np.unique(ids, return_index=True)
    return table.take(pa.array(first))


class StudyFolder:
    """The stable output folder of one study plan (see the module docstring).

    Parameters
    ----------
    path : Path
        The folder (created if absent).
    study : Study
    argument : str
        The option that named it, for messages.

    Raises
    ------
    ArgumentError
        When the folder cannot be created, is not empty and holds no study, holds another plan,
        or is being written by another invocation.
    """

    def __init__(self, path: Path, study: Study, argument: str = "--out") -> None:
        self.path = check_output_dir(Path(path), argument)
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.path / ".lock", "w")  # held until close()
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            raise ArgumentError(argument, f"{str(path)!r} is being written by another "
                                f"twin sweep") from None
        self.plan_sha256 = study.plan_sha256()
        self.schema = result_schema(study.parameter_paths,
                                    {"plan_sha256": self.plan_sha256, "study": study.name})
        self.parts = self.path / "parts"
        try:
            self._claim(study, argument)
        except BaseException:
            self.close()
            raise
        self.parts.mkdir(exist_ok=True)

    def _claim(self, study: Study, argument: str) -> None:
        manifest = self.path / MANIFEST
        if manifest.exists():
            held = json.loads(manifest.read_text(encoding="utf-8"))
            if held.get("plan_sha256") != self.plan_sha256:
                raise ArgumentError(argument, f"{str(self.path)!r} holds the results of another "
                                    f"plan (study {held.get('study')!r}, plan "
                                    f"{str(held.get('plan_sha256'))[:12]}; this one "
                                    f"{self.plan_sha256[:12]}): choose another folder or "
                                    f"remove it")
            return
        if any(p.name != ".lock" for p in self.path.iterdir()):
            raise ArgumentError(argument, f"{str(self.path)!r} is not empty and holds no study "
                                f"({MANIFEST} missing): choose an empty or new folder")
        atomic_write(self.path / "study.toml", Path(study.source).read_bytes())
        atomic_write(self.path / "spec.toml", study.spec_text.encode("utf-8"))
        atomic_write(manifest, (dumps({"study": study.name, "plan_sha256": self.plan_sha256,
                                       "spec_sha256": study.spec_sha256,
                                       "n_runs": study.n_runs}, indent=2) + "\n").encode())

    def finished_ids(self) -> set[int]:
        """Run ids that already have a row."""
        table = self.read()
        return set(table.column("run_id").to_pylist())

    def write_rows(self, rows: Sequence[dict[str, Any]]) -> Path:
        """One part file of finished rows (written whole, then renamed into place)."""
        table = pa.Table.from_pylist(list(rows), schema=self.schema)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        name = f"part-{min(r['run_id'] for r in rows):07d}-{uuid.uuid4().hex[:12]}.parquet"
        return atomic_write(self.parts / name, sink.getvalue().to_pybytes())

    def read(self) -> pa.Table:
        """Every finished row, one per run id, sorted by run id."""
        table = ds.dataset(self.parts, format="parquet", schema=self.schema).to_table()
        return unique_rows(table) if table.num_rows else table

    def write_results(self) -> Path:
        """``results.parquet``: :meth:`read` as one file."""
        sink = pa.BufferOutputStream()
        pq.write_table(self.read(), sink)
        return atomic_write(self.path / "results.parquet", sink.getvalue().to_pybytes())

    def write_json(self, name: str, obj: dict[str, Any]) -> Path:
        return atomic_write(self.path / name, (dumps(obj, indent=2) + "\n").encode())

    def close(self) -> None:
        """Release the folder's lock."""
        if not self._lock.closed:
            self._lock.close()

    def __enter__(self) -> StudyFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
