"""The FMU's variables: names, causality, variability, SI units and descriptions, written once.

The names are the public interface a lab's Simulink model, OpenModelica system or Python
master wires to (docs/fmu.md lists them); units are declared in ``<UnitDefinitions>`` by their
SI base units (FMI 2.0, section 2.2.2), the angle ``deg`` of ``alpha0_deg`` as ``rad`` with its
factor.  pythonfmu writes the variables without units and the model structure without its
initial unknowns: :func:`add_units` and :func:`add_initial_unknowns` complete the description
it builds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.etree.ElementTree import Element, SubElement

# SI base-unit exponents (kg, m, s, rad) and factor of each unit used by a variable.
UNITS: dict[str, tuple[dict[str, int], float]] = {
    "s": ({"s": 1}, 1.0),
    "rad": ({"rad": 1}, 1.0),
    "deg": ({"rad": 1}, math.pi / 180.0),
    "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "1/m": ({"m": -1}, 1.0),
    "m": ({"m": 1}, 1.0),
    "kg": ({"kg": 1}, 1.0),
    "kg.m2": ({"kg": 1, "m": 2}, 1.0),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "N.m2": ({"kg": 1, "m": 3, "s": -2}, 1.0),
    "N.m.s/rad": ({"kg": 1, "m": 2, "s": -1, "rad": -1}, 1.0),
    "1/s": ({"s": -1}, 1.0),
}


@dataclass(frozen=True)
class Parameter:
    """A parameter of the FMU and the spec field it overrides.

    Attributes
    ----------
    name : str
        The FMU variable's name.
    unit : str
        A key of :data:`UNITS`.
    variability : {"fixed", "tunable"}
        ``fixed``: set before the simulation starts (it defines the model or its initial
        equilibrium); ``tunable``: may also be changed between steps, taking effect from the
        next step on.
    description : str
    """

    name: str
    unit: str
    variability: str
    description: str


@dataclass(frozen=True)
class Output:
    """An output of the FMU (``discrete`` for integer codes and values set at initialisation)."""

    name: str
    unit: str | None
    description: str
    kind: str = "real"
    variability: str = "continuous"


INPUT_TORQUE = ("torque_nm", "N.m",
                "Motor torque on the crank added to holding_torque_nm (N m, counter-clockwise), "
                "held over each step (zero-order hold), as `twin simulate --torque`")

_LINKS = ("crank", "coupler", "follower")
_ENDS = {"crank": ("A", "B"), "coupler": ("B", "C"), "follower": ("D", "C")}

PARAMETERS: tuple[Parameter, ...] = (
    *(Parameter(f"{link}_ej_nm2", "N.m2", "fixed",
                f"Flexural stiffness EJ of the {link} (spec links.{link}.flexural_stiffness_nm2)")
      for link in _LINKS),
    Parameter("mass_b_kg", "kg", "fixed", "Lumped mass of the bearing at B (joints.mass_b_kg)"),
    Parameter("mass_c_kg", "kg", "fixed", "Lumped mass of the bearing at C (joints.mass_c_kg)"),
    Parameter("inertia_a_kgm2", "kg.m2", "fixed",
              "Concentrated inertia at A: rotor, brake, wheel, collar (joints.inertia_a_kgm2)"),
    Parameter("inertia_d_kgm2", "kg.m2", "fixed",
              "Concentrated inertia of the shaft at D (joints.inertia_d_kgm2)"),
    Parameter("rayleigh_mass_1_per_s", "1/s", "tunable",
              "Rayleigh damping, mass-proportional coefficient of eq. (21) "
              "(damping.mass_proportional_1_per_s)"),
    Parameter("rayleigh_stiffness_s", "s", "tunable",
              "Rayleigh damping, stiffness-proportional coefficient of eq. (21) "
              "(damping.stiffness_proportional_s)"),
    Parameter("alpha0_deg", "deg", "fixed",
              "Crank angle of the static equilibrium the FMU starts from (deg)"),
    Parameter("coulomb_friction_nm", "N.m", "tunable",
              "Coulomb friction Tc on the motor shaft (motor.coulomb_friction_nm)"),
    Parameter("viscous_friction_nm_s_per_rad", "N.m.s/rad", "tunable",
              "Viscous friction b on the motor shaft (motor.viscous_friction_nm_s_per_rad)"),
    Parameter("friction_smoothing_rad_per_s", "rad/s", "tunable",
              "Speed scale w_s of the smoothed Coulomb friction Tc tanh(w/w_s) "
              "(motor.friction_smoothing_rad_per_s)"),
)

OUTPUTS: tuple[Output, ...] = (
    Output("holding_torque_nm", "N.m",
           "Motor torque holding the static equilibrium at alpha0_deg (N m); the plant's "
           "torque is holding_torque_nm + torque_nm", variability="discrete"),
    Output("alpha_rad", "rad", "Crank angle at joint A, alpha = q + elastic rotation at A "
                               "(rad, counter-clockwise from +x)"),
    Output("alpha_dot_rad_per_s", "rad/s", "Crank angular rate d(alpha)/dt at A (rad/s)"),
    Output("c1_per_m", "1/m", "Curvature of the crank at its gauge (40 % from A), 1/m, "
                              "positive bending towards its counter-clockwise side"),
    Output("c2_per_m", "1/m", "Curvature of the coupler at its midpoint gauge (1/m)"),
    Output("c3_per_m", "1/m", "Curvature of the follower at its midpoint gauge (1/m)"),
    *(out for link in _LINKS for out in (
        Output(f"{link}_tip_deflection_m", "m",
               f"Deflection of the {link}'s end {_ENDS[link][1]} from the tangent of the link "
               f"at {_ENDS[link][0]} (m, towards its counter-clockwise side)"),
        Output(f"{link}_mid_deflection_m", "m",
               f"Deflection of the {link}'s midpoint from the chord "
               f"{_ENDS[link][0]}{_ENDS[link][1]} (m, towards its counter-clockwise side)"))),
    Output("friction_torque_nm", "N.m",
           "Mean motor-shaft friction torque over the last step (N m; 0 without friction)"),
)

SENSOR_OUTPUTS: tuple[Output, ...] = (
    Output("drive_alpha_rad", "rad",
           "The drive's low-passed crank angle before the encoder's quantisation (rad)"),
    Output("encoder_count", None, "The encoder card's wrapping counter after the drive's "
           "low-pass (as `twin run` reads it)", kind="integer", variability="discrete"),
    Output("encoder_sectors", None, "The counter unwrapped: encoder sectors from alpha = 0 "
           "(the controller's unit)", kind="integer", variability="discrete"),
    Output("adc_c1", None, "ADC code of the crank's strain-gauge amplifier",
           kind="integer", variability="discrete"),
    Output("adc_c3", None, "ADC code of the follower's strain-gauge amplifier",
           kind="integer", variability="discrete"),
)


def outputs(with_sensors: bool) -> tuple[Output, ...]:
    """The outputs of an FMU exported with or without ``--with-sensors``."""
    return OUTPUTS + (SENSOR_OUTPUTS if with_sensors else ())


def variable_units(with_sensors: bool) -> dict[str, str]:
    """Unit of every Real variable, by name."""
    units = {INPUT_TORQUE[0]: INPUT_TORQUE[1]}
    units.update({p.name: p.unit for p in PARAMETERS})
    units.update({o.name: o.unit for o in outputs(with_sensors) if o.unit is not None})
    return units


def add_units(root: Element, units: dict[str, str]) -> None:
    """Add ``<UnitDefinitions>`` (after ``<CoSimulation>``, as the schema orders it) and the
    ``unit`` of every named Real variable to a model description built by pythonfmu."""
    used = sorted(set(units.values()))
    definitions = Element("UnitDefinitions")
    for name in used:
        exponents, factor = UNITS[name]
        unit = SubElement(definitions, "Unit", name=name)
        attributes = {k: str(v) for k, v in exponents.items()}
        if factor != 1.0:
            attributes["factor"] = repr(factor)
        SubElement(unit, "BaseUnit", attributes)
    position = list(root).index(root.find("CoSimulation")) + 1
    root.insert(position, definitions)
    for variable in root.find("ModelVariables"):
        real = variable.find("Real")
        if real is not None and variable.get("name") in units:
            real.set("unit", units[variable.get("name")])


def add_initial_unknowns(root: Element) -> None:
    """Add ``<InitialUnknowns>`` to the ``<ModelStructure>`` pythonfmu writes with only its
    ``<Outputs>``: every output is computed in initialisation mode (FMI 2.0, section 2.2.8)."""
    structure = root.find("ModelStructure")
    outputs_node = structure.find("Outputs")
    if outputs_node is None:
        return
    initial = SubElement(structure, "InitialUnknowns")
    for unknown in outputs_node:
        SubElement(initial, "Unknown", index=unknown.get("index"))
