"""Calibration of the twin from a rig's logs (``twin calibrate``, docs/calibration.md).

``logs`` (the logs cut into open-loop segments) -> ``parameters`` (spec numbers by TOML path,
the fit's coordinates) -> ``evaluate`` (the twin over the segments, weighted residuals: the Dask
task) -> ``fit`` (scipy least squares, Jacobians in batches) with ``identifiability`` (what the
logs determine, uncertainties, correlations) -> ``spec_writer`` (the base spec's text with the
fitted numbers), ``report``, ``figures``; ``session`` strings them together; ``table4`` fits the
step experiment to a row of Table 4 instead of to logs.
"""
