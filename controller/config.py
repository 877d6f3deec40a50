"""Controller parameters: Table 3 of [Trevisani 2003] plus the choices the paper leaves open.

The gains act on the crank angle in encoder sectors, as the paper's do; which encoder (sectors
per revolution) is the signal chain's business (:mod:`hil.signals`), not the controller's.
The default values live in the ``[controller]`` table of the prototype spec
(``model_builder/linkages/trevisani2003.toml``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

from model_builder.errors import SpecError
from model_builder.tables import TableReader, read_toml

INTEGRAL_READINGS = ("eq29", "per_sample")
DERIVATIVE_DISCRETISATIONS = ("tustin", "backward_euler")
DERIVATIVE_LIMITS = ("output", "state")


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the control scheme of section 4.3 (Table 3), sectors and SI units.

    Attributes
    ----------
    sampling_time_s : float
        T, the time between two samples (s), eq. (28).
    kp_nm_per_sector : float
        Kp of eq. (27), N m per sector of position error.
    kd_nm_s_per_sector : float
        Kd of eq. (25), N m per (sector/s) of filtered error rate.
    tc_s : float
        Tc of D(s) = s / (1 + s Tc), eq. (24), s.
    s1_sectors_per_s : float
        S1, the limit on the filtered error rate, eq. (26).
    ki_nm_per_sector_s : float
        Ki of eq. (29).  With ``integral_reading = "eq29"`` M_i = Ki T sum(e_j), so Ki is in
        N m per (sector s); with ``"per_sample"`` M_i = Ki sum(e_j) and the same number is read
        as N m per sector.
    s2_sectors : float
        S2, the bound on each error sample entering the sum, eq. (30).
    s3_sectors : float
        S3, the bound on the sum of the errors, eq. (31).
    kc1_nm2, kc3_nm2 : float
        Kc1, Kc3 of eq. (32), N m per (1/m) of detrended curvature: the paper's magnitudes.
    vibration_sign_c1, vibration_sign_c3 : int
        +1 or -1: the sign that makes M_ci = sign * Kci * Cbar_i damp, in this project's
        curvature convention (:class:`~model_builder.plant.Measurement`).  Not in the paper.
    n_detrend_samples : int
        n, the number of previous samples averaged to detrend the curvatures.
    torque_limit_nm : float
        The motor's torque limit; the summed torque is clipped to +-this.
    integral_reading : str
        ``"eq29"`` (M_i = Ki T sum e, the literal eq. (29)) or ``"per_sample"`` (M_i = Ki sum e).
    derivative_discretisation : str
        ``"tustin"`` or ``"backward_euler"``, for D(s) of eq. (24).
    derivative_limit : str
        Where S1 acts: ``"output"`` (the filter stays linear, its output is clipped) or
        ``"state"`` (the clipped value is also the filter's memory).
    source : str
        Where the table was read from.
    """

    sampling_time_s: float
    kp_nm_per_sector: float
    kd_nm_s_per_sector: float
    tc_s: float
    s1_sectors_per_s: float
    ki_nm_per_sector_s: float
    s2_sectors: float
    s3_sectors: float
    kc1_nm2: float
    kc3_nm2: float
    vibration_sign_c1: int
    vibration_sign_c3: int
    n_detrend_samples: int
    torque_limit_nm: float
    integral_reading: str
    derivative_discretisation: str
    derivative_limit: str
    source: str = "<memory>"

    def without_vibration_control(self) -> ControllerConfig:
        """The paper's comparison case: Kc1 = Kc3 = 0, position control unchanged."""
        return replace(self, kc1_nm2=0.0, kc3_nm2=0.0)


FIELD_NAMES = [f.name for f in fields(ControllerConfig) if f.name != "source"]


def load_controller_config(path: str | Path) -> ControllerConfig:
    """Read the ``[controller]`` table of ``path`` (a spec, or a file holding only that table).

    Raises
    ------
    SpecError
        Naming the field, e.g. ``controller.kp_nm_per_sector``, when a value is missing, of the
        wrong type or out of range, when a field is unknown, or when there is no such table.
    """
    data, source = read_toml(path)
    if "controller" not in data:
        raise SpecError("controller", "is missing (expected a table)", source)
    return controller_config_from_table(TableReader(data["controller"], "controller", source))


def controller_config_from_table(r: TableReader) -> ControllerConfig:
    """Build a checked :class:`ControllerConfig` from the reader of a ``[controller]`` table."""
    r.only(FIELD_NAMES)
    return ControllerConfig(
        sampling_time_s=r.number("sampling_time_s", positive=True, maximum=1.0),
        kp_nm_per_sector=r.number("kp_nm_per_sector", minimum=0.0),
        kd_nm_s_per_sector=r.number("kd_nm_s_per_sector", minimum=0.0),
        tc_s=r.number("tc_s", positive=True),
        s1_sectors_per_s=r.number("s1_sectors_per_s", positive=True),
        ki_nm_per_sector_s=r.number("ki_nm_per_sector_s", minimum=0.0),
        s2_sectors=r.number("s2_sectors", positive=True),
        s3_sectors=r.number("s3_sectors", positive=True),
        kc1_nm2=r.number("kc1_nm2", minimum=0.0),
        kc3_nm2=r.number("kc3_nm2", minimum=0.0),
        vibration_sign_c1=r.sign("vibration_sign_c1"),
        vibration_sign_c3=r.sign("vibration_sign_c3"),
        n_detrend_samples=r.integer("n_detrend_samples", minimum=1, maximum=100_000),
        torque_limit_nm=r.number("torque_limit_nm", positive=True),
        integral_reading=r.choice("integral_reading", INTEGRAL_READINGS),
        derivative_discretisation=r.choice("derivative_discretisation",
                                           DERIVATIVE_DISCRETISATIONS),
        derivative_limit=r.choice("derivative_limit", DERIVATIVE_LIMITS),
        source=r.source,
    )
