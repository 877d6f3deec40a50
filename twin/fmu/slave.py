"""What runs inside the FMU: the ERLS plant of the embedded spec behind pythonfmu's FMI 2.0 slave.

The FMU starts at rest at the static equilibrium at ``alpha0_deg`` under ``holding_torque_nm``;
each ``doStep(t, h)`` holds ``holding_torque_nm + torque_nm`` on the plant for ``h`` (zero-order
hold, exactly as ``twin simulate --torque``).  A step of any size is cut into the fewest equal
intervals not longer than the spec's loop period T (``[controller].sampling_time_s``), and the
plant integrates each at its own step (:data:`~model_builder.erls.plant.DEFAULT_STEP_S`, the
accuracy criterion of ``twin bench``), so a 2 ms communication step is exactly a tick of
``twin simulate``.  With the rig's signals (``--with-sensors``) each interval also advances the
drive's low-pass and reads the encoder card and the ADCs through :mod:`hil.signals`, the chain
``twin run`` uses.

A solver failure (the singular pose of the ERLS, a diverged Newton iteration) ends the step
with ``fmi2Discard`` and the message in the FMU's log; the outputs keep the last good state.
``getFMUstate``/``setFMUstate`` copy the whole integrator state (:meth:`ErlsPlant.snapshot`), so
a restored FMU repeats its steps to the last bit; the state serialises to JSON.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from hil.signals import (D_IN, D_OUT, D_SECTORS, O_ADC1, O_ADC3, O_COUNT, O_DRIVE, O_SECTORS,
                         cards_k, chain_parameters, decode_k, sense_k)
from model_builder.erls.deflections import deflection_stations, link_deflections
from model_builder.erls.plant import ErlsPlant, PlantSnapshot
from model_builder.errors import ArgumentError, TwinError
from model_builder.friction import MotorFriction
from model_builder.spec import LinkageSpec
from twin.fmu.interface import (INPUT_TORQUE, PARAMETERS, add_initial_unknowns, add_units, outputs,
                                variable_units)
from twin.loop.configuration import load_configuration

MODEL_NAME = "FlexibleFourBarTwin"
SPEC_FILE = "spec.toml"
EXPORT_FILE = "export.json"
DEFAULT_STOP_S = 1.5


ENTRY_NAMESPACES: list[dict] = []
"""One reference to the entry script's namespace per execution of it (see
:func:`hold_entry_namespace`)."""


def hold_entry_namespace(namespace: dict) -> None:
    """Hold a reference to the FMU entry script's namespace, once per execution of the script.

    pythonfmu 0.7.0's binary executes the entry script at every ``fmi2Instantiate`` and then
    releases a reference to the script module's namespace that it never owned (the borrowed
    dict of ``PyModule_GetDict``): without a reference held for each execution the namespace
    is freed by the third instantiation in a process, which then crashes (seen with fmpy).
    """
    ENTRY_NAMESPACES.append(namespace)


def spec_parameters(spec: LinkageSpec, alpha0_deg: float) -> dict[str, float]:
    """The FMU's parameters (:data:`~twin.fmu.interface.PARAMETERS`) as ``spec`` sets them."""
    friction = spec.motor_friction
    values = {f"{link.name}_ej_nm2": link.flexural_stiffness_nm2 for link in spec.links}
    values.update(mass_b_kg=spec.mass_b_kg, mass_c_kg=spec.mass_c_kg,
                  inertia_a_kgm2=spec.inertia_a_kgm2, inertia_d_kgm2=spec.inertia_d_kgm2,
                  rayleigh_mass_1_per_s=spec.rayleigh_mass_1_per_s,
                  rayleigh_stiffness_s=spec.rayleigh_stiffness_s, alpha0_deg=alpha0_deg,
                  coulomb_friction_nm=friction.coulomb_nm,
                  viscous_friction_nm_s_per_rad=friction.viscous_nm_s_per_rad,
                  friction_smoothing_rad_per_s=friction.smoothing_rad_per_s)
    return {k: float(v) for k, v in values.items()}


def spec_with_parameters(spec: LinkageSpec, values: dict[str, float]) -> LinkageSpec:
    """``spec`` with the FMU's parameter ``values`` in place of its own, each checked.

    Raises
    ------
    ArgumentError
        Naming the FMU variable whose value is not finite, not positive (stiffness, smoothing)
        or negative (masses, inertias, damping, friction), or friction without a hub inertia.
    """
    for name, value in values.items():
        if name == "alpha0_deg":
            wrong, expected = not math.isfinite(value), "a finite angle (deg)"
        elif name.endswith("_ej_nm2") or name == "friction_smoothing_rad_per_s":
            wrong, expected = not (math.isfinite(value) and value > 0.0), "a positive value"
        else:
            wrong, expected = not (math.isfinite(value) and value >= 0.0), "a value >= 0"
        if wrong:
            raise ArgumentError(name, f"expected {expected}, got {value!r}")
    friction = MotorFriction(values["coulomb_friction_nm"],
                             values["viscous_friction_nm_s_per_rad"],
                             values["friction_smoothing_rad_per_s"])
    if not friction.is_zero and values["inertia_a_kgm2"] == 0.0:
        raise ArgumentError("inertia_a_kgm2", "expected > 0 with motor friction (its sampling "
                            "is bounded by the hub inertia), got 0")
    links = {link.name: replace(link, flexural_stiffness_nm2=values[f"{link.name}_ej_nm2"])
             for link in spec.links}
    return replace(spec, **links, mass_b_kg=values["mass_b_kg"], mass_c_kg=values["mass_c_kg"],
                   inertia_a_kgm2=values["inertia_a_kgm2"],
                   inertia_d_kgm2=values["inertia_d_kgm2"],
                   rayleigh_mass_1_per_s=values["rayleigh_mass_1_per_s"],
                   rayleigh_stiffness_s=values["rayleigh_stiffness_s"], motor_friction=friction)


class FlexibleFourBarTwin(Fmi2Slave):
    """The FMU's slave: one ERLS plant (and signal chain) per FMU instance.

    pythonfmu instantiates it with the FMU's unpacked ``resources`` folder, which holds the
    spec (``spec.toml``) and the export record (``export.json``: mesh, ``with_sensors``, the
    spec's SHA-256, the exporting environment).
    """

    author = "flexible-four-bar-twin"
    license = "MIT"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        resources = Path(self.resources)
        self.record = json.loads((resources / EXPORT_FILE).read_text(encoding="utf-8"))
        self.configuration = load_configuration(resources / SPEC_FILE)
        self.modelName = MODEL_NAME
        self.description = self.record["description"]
        self.version = self.record["project"]["version"]
        self.mesh = tuple(self.record["mesh"])
        self.with_sensors = bool(self.record["with_sensors"])
        self.sampling_time_s = self.configuration.sampling_time_s
        self.default_experiment = DefaultExperiment(0.0, DEFAULT_STOP_S, self.sampling_time_s)
        self.parameters = spec_parameters(self.configuration.linkage,
                                          float(self.record["alpha0_deg"]))
        self.torque_nm = 0.0
        self.plant: ErlsPlant | None = None
        self.failure = ""
        self._applied: dict[str, float] = {}
        self._chain_state = np.zeros(3)
        self._cards = np.zeros(8)
        self._chains: dict[float, np.ndarray] = {}
        self._outputs = outputs(self.with_sensors)
        self.values = dict.fromkeys((o.name for o in self._outputs), math.nan)
        self._register()

    # --- the FMI interface -------------------------------------------------------------------

    def _register(self) -> None:
        name, _, description = INPUT_TORQUE
        self.register_variable(Real(name, causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous,
                                    description=description))
        for p in PARAMETERS:
            self.register_variable(Real(
                p.name, causality=Fmi2Causality.parameter,
                variability=Fmi2Variability[p.variability], description=p.description,
                getter=lambda n=p.name: self.parameters[n],
                setter=lambda v, n=p.name, fixed=p.variability == "fixed":
                    self._set_parameter(n, float(v), fixed)))
        for o in self._outputs:
            kind = Integer if o.kind == "integer" else Real
            self.register_variable(kind(
                o.name, causality=Fmi2Causality.output,
                variability=Fmi2Variability[o.variability], description=o.description,
                getter=lambda n=o.name: self.values[n]))

    def to_xml(self, model_options: dict[str, str] | None = None):
        """pythonfmu's model description with SI units and the initial unknowns."""
        root = super().to_xml(model_options or {})
        add_units(root, variable_units(self.with_sensors))
        add_initial_unknowns(root)
        return root

    def _set_parameter(self, name: str, value: float, fixed: bool) -> None:
        """Store a parameter; a fixed one set after initialisation is ignored with a warning
        (pythonfmu turns any exception into fmi2Fatal, which would end every instance)."""
        if fixed and self.plant is not None:
            self.log(f"{name} is a fixed parameter: the value {value!r} set after "
                     f"initialisation is ignored (set it before, or reset the FMU)",
                     Fmi2Status.warning)
            return
        self.parameters[name] = value

    def exit_initialization_mode(self) -> None:
        """Build the plant from the parameters and put it at the static equilibrium.

        A parameter out of range or an equilibrium that cannot be found is logged as an error
        and leaves the outputs NaN; every ``doStep`` then returns ``fmi2Discard`` with the
        reason.  Raising instead would make pythonfmu 0.7.0 release the slave twice (its
        exception handler and its destructor both drop their references), corrupting the
        host's heap.
        """
        self.failure = ""
        try:
            plant = self._build_plant(self.parameters)
            m = plant.reset(math.radians(self.parameters["alpha0_deg"]))
        except TwinError as exc:
            self.failure = f"initialisation failed: {exc}"
            self.log(self.failure, Fmi2Status.error)
            return
        self.plant = plant
        if self.with_sensors:
            self._reset_chain(m.alpha_rad, m.c1_per_m, m.c3_per_m)
        self._publish(m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance by ``step_size`` (s); false (``fmi2Discard``, the reason logged) if the plant
        failed or refused its input (a torque that is not finite, a tunable parameter out of
        range)."""
        plant = self.plant
        if plant is None:
            self.log(self.failure or "doStep before exitInitializationMode",
                     Fmi2Status.discard)
            return False
        n = max(1, math.ceil(step_size / self.sampling_time_s - 1e-9))
        dt = step_size / n
        torque = plant.holding_torque_nm + self.torque_nm
        try:
            if self.parameters != self._applied:
                self._retune()
            for _ in range(n):
                m = plant.advance(torque, dt)
                if self.with_sensors:
                    sense_k(self._chain(dt), self._chain_state, m.alpha_rad, m.c1_per_m,
                            m.c3_per_m, self._cards)
        except TwinError as exc:
            self.log(f"t = {current_time:.6f} s, step {step_size:g} s: {exc}",
                     Fmi2Status.discard)
            return False
        self._publish(m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m)
        return True

    # --- FMU state ---------------------------------------------------------------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        plant = self.plant
        state = {"parameters": dict(self.parameters), "applied": dict(self._applied),
                 "torque_nm": self.torque_nm, "values": dict(self.values),
                 "chain": self._chain_state.tolist(), "plant": None}
        if plant is not None:
            s = plant.snapshot()
            state["plant"] = {"integrator": s.integrator.tolist(), "out": s.out.tolist(),
                              "t_s": s.t_s, "n_steps": s.n_steps, "n_iterations": s.n_iterations,
                              "friction_torque_nm": s.friction_torque_nm,
                              "holding_torque_nm": s.holding_torque_nm, "status": s.status,
                              "message": s.message}
        return state

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        self.parameters = dict(state["parameters"])
        self.torque_nm = float(state["torque_nm"])
        self.values = dict(state["values"])
        self._chain_state[:] = state["chain"]
        saved = state["plant"]
        if saved is None:
            self.plant, self._applied = None, {}
            return
        if self.plant is None or self._applied != state["applied"]:
            self.plant = self._build_plant(state["applied"])
        self.plant.restore(PlantSnapshot(
            np.array(saved["integrator"]), np.array(saved["out"]), saved["t_s"],
            saved["n_steps"], saved["n_iterations"], saved["friction_torque_nm"],
            saved["holding_torque_nm"], saved["status"], saved["message"]))

    # --- inside ------------------------------------------------------------------------------

    def _build_plant(self, values: dict[str, float]) -> ErlsPlant:
        """A plant of the embedded spec under the parameter ``values`` (kept as applied)."""
        plant = ErlsPlant(spec_with_parameters(self.configuration.linkage, values), self.mesh,
                          link_points=False)
        self._applied = dict(values)
        self._stations = deflection_stations(plant.model)
        model = plant.model
        self._a_in = int(np.flatnonzero(model.independent == model.arrays.dof_a)[0])
        return plant

    def _retune(self) -> None:
        """Tunable parameters changed between steps: the same motion, continued on a plant
        built with them (the fixed ones cannot change once initialised)."""
        snapshot = self.plant.snapshot()
        self.plant = self._build_plant(self.parameters)
        self.plant.restore(snapshot)

    def _chain(self, dt_s: float) -> np.ndarray:
        """The signal chain's parameters with the drive's low-pass sampled at ``dt_s``."""
        cp = self._chains.get(dt_s)
        if cp is None:
            cp = self._chains[dt_s] = chain_parameters(self.configuration.signals, dt_s)
        return cp

    def _reset_chain(self, alpha_rad: float, c1_per_m: float, c3_per_m: float) -> None:
        """The drive's filter settled at rest and the first frame decoded from sector 0, as
        :meth:`~twin.loop.discrete.ControlLoop.reset` does."""
        cp = self._chain(self.sampling_time_s)
        ds = self._chain_state
        ds[D_IN] = ds[D_OUT] = alpha_rad
        cards_k(cp, alpha_rad, c1_per_m, c3_per_m, self._cards)
        out = self._cards
        ds[D_SECTORS] = decode_k(cp, int(out[O_COUNT]), int(out[O_ADC1]), int(out[O_ADC3]), 0,
                                 out)

    def _publish(self, alpha_rad: float, c1: float, c2: float, c3: float) -> None:
        plant = self.plant
        x, v = plant.state
        deflections = link_deflections(self._stations, plant.model, x)
        values = self.values
        values.update(holding_torque_nm=plant.holding_torque_nm, alpha_rad=alpha_rad,
                      alpha_dot_rad_per_s=float(v[-1] + v[self._a_in]), c1_per_m=c1,
                      c2_per_m=c2, c3_per_m=c3, friction_torque_nm=plant.friction_torque_nm)
        for link, name in enumerate(("crank", "coupler", "follower")):
            values[f"{name}_tip_deflection_m"] = float(deflections[link, 0])
            values[f"{name}_mid_deflection_m"] = float(deflections[link, 1])
        if self.with_sensors:
            out = self._cards
            values.update(drive_alpha_rad=float(out[O_DRIVE]), encoder_count=int(out[O_COUNT]),
                          encoder_sectors=int(out[O_SECTORS]), adc_c1=int(out[O_ADC1]),
                          adc_c3=int(out[O_ADC3]))
