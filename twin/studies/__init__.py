"""Parameter studies and robust gain tuning, run on dask.distributed (``docs/studies.md``).

- :mod:`~twin.studies.plan`: study files, runs (id, seed, values); :mod:`~twin.studies.document`:
  spec numbers by TOML path;
- :mod:`~twin.studies.task`: the task, a pure function (spec, parameters, seed) -> row, with no
  Dask in it; :mod:`~twin.studies.criteria`: limit cycles;
- :mod:`~twin.studies.runner`: the cluster and the execution of runs on it;
  :mod:`~twin.studies.store`: the crash-safe, resumable Parquet folder;
  :mod:`~twin.studies.sweep`, :mod:`~twin.studies.summary`, :mod:`~twin.studies.figures`;
- :mod:`~twin.studies.tune_file`, :mod:`~twin.studies.tuning` (CMA-ES, verdicts),
  :mod:`~twin.studies.tune_run` (on Dask, the Exudyn re-check, the outputs).
"""
