"""The twin as an FMI 2.0 co-simulation unit: `twin export-fmu` and what runs inside the FMU.

``interface`` lists the FMU's variables (names, causality, variability, SI units, descriptions)
and writes them into ``modelDescription.xml``; ``slave`` is the class the FMU runs (the ERLS
plant of the embedded spec, the rig's signal chain of :mod:`hil.signals` with
``--with-sensors``); ``entry`` is the script the FMU loads first, which finds the project's
Python environment; ``export`` builds the FMU with pythonfmu and checks it with fmpy; ``host``
drives an FMU through fmpy as a :class:`~model_builder.plant.Plant`, so the project's loop and
controller can be closed around it.
"""
