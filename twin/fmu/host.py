"""An exported FMU driven through fmpy as a :class:`~model_builder.plant.Plant`.

The project's loop and controller then close around the FMU exactly as around the ERLS plant
(``run_step(configuration, plant=FmuPlant(path))``): every tick goes through fmpy's
``fmi2SetReal``/``fmi2DoStep``/``fmi2GetReal`` and pythonfmu's binary, as in any other FMI
master.  The benchmark and the tests use it; so can a user checking an FMU before handing it on.
"""

from __future__ import annotations

import math
import shutil
from ctypes import byref
from pathlib import Path

from model_builder.errors import PlantStateError
from model_builder.plant import Measurement, SteppedPlant

SIGNALS = ("alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m")


class FmuPlant(SteppedPlant):
    """An FMU exported by ``twin export-fmu``, instantiated once and reset for every run.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    parameters : dict, optional
        Start values of FMU parameters (by name), set before every initialisation; ``reset``
        sets ``alpha0_deg`` itself.

    Attributes
    ----------
    messages : list of str
        What the FMU logged (a failed step says why here).
    """

    name = "fmu"

    def __init__(self, path: Path, parameters: dict[str, float] | None = None) -> None:
        super().__init__()
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
        from fmpy.fmi2 import defaultCallbacks
        from fmpy.logging import addLoggerProxy
        self.description = read_model_description(str(path))
        self.references = {v.name: v.valueReference for v in self.description.modelVariables}
        self.parameters = dict(parameters or {})
        self.messages: list[str] = []
        self._unzipped = extract(str(path))
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        addLoggerProxy(byref(callbacks))
        self._callbacks = callbacks
        self.fmu = FMU2Slave(guid=self.description.guid, unzipDirectory=self._unzipped,
                             modelIdentifier=self.description.coSimulation.modelIdentifier,
                             instanceName="twin")
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        self._instantiated = True
        self._initialised = False
        self._signals = [self.references[n] for n in SIGNALS]
        self._torque = [self.references["torque_nm"]]

    def _log(self, component, instance, status, category, message) -> None:
        self.messages.append(message.decode("utf-8", "replace"))

    def real(self, name: str) -> float:
        """The current value of a Real variable of the FMU."""
        return float(self.fmu.getReal([self.references[name]])[0])

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        fmu = self.fmu
        if self._initialised:
            fmu.reset()
        fmu.setupExperiment(startTime=0.0)
        values = {**self.parameters, "alpha0_deg": math.degrees(alpha0_rad)}
        fmu.setReal([self.references[n] for n in values], list(values.values()))
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._initialised = True
        holding = self.real("holding_torque_nm")
        if not math.isfinite(holding):
            raise PlantStateError(f"the FMU did not initialise: "
                                  f"{self.messages[-1] if self.messages else 'no message'}")
        return self._measurement(0.0), holding

    def _advance_impl(self, torque_nm: float, dt_s: float
                      ) -> tuple[Measurement | None, int, float, str]:
        from fmpy.fmi1 import FMICallException
        fmu = self.fmu
        fmu.setReal(self._torque, [torque_nm - self.holding_torque_nm])
        try:
            fmu.doStep(self.t_s, dt_s)
        except FMICallException as exc:
            return None, 0, 0.0, "; ".join(self.messages[-1:]) or str(exc)
        return self._measurement(self.t_s + dt_s), 1, dt_s, ""

    def _measurement(self, t_s: float) -> Measurement:
        alpha, c1, c2, c3 = self.fmu.getReal(self._signals)
        return Measurement(t_s, alpha, c1, c2, c3)

    def close(self) -> None:
        """Terminate and free the instance, remove the unpacked FMU."""
        if self._instantiated:
            self._instantiated = False
            try:
                if self._initialised and self.status == "running":
                    self.fmu.terminate()
            finally:
                self.fmu.freeInstance()
                shutil.rmtree(self._unzipped, ignore_errors=True)

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
