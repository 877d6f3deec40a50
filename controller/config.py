"""Controller parameters: Table 3 of [Trevisani 2003] plus the choices the paper leaves open.

The gains act on the crank angle in encoder sectors (2^14 per revolution), as the paper's do.
The default values live in the ``[controller]`` table of the prototype spec
(``model_builder/linkages/trevisani2003.toml``); :func:`load_controller_config` reads that table
from a spec file or from a file holding only that table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from controller.tables import TableReader, read_table

SECTORS_PER_REV = 2**14
INTEGRAL_READINGS = ("eq29", "per_sample")
DERIVATIVE_DISCRETISATIONS = ("tustin", "backward_euler")
DERIVATIVE_LIMITS = ("output", "state")


def rad_to_sectors(angle_rad: float) -> float:
    """Crank angle (rad) in encoder sectors (2^14 per revolution), not rounded."""
    return angle_rad * SECTORS_PER_REV / (2.0 * math.pi)


def sectors_to_rad(sectors: float) -> float:
    """Encoder sectors (2^14 per revolution) as an angle in rad."""
    return sectors * (2.0 * math.pi) / SECTORS_PER_REV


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


def load_controller_config(path: str | Path | None = None, *, fallback: bool = False
                           ) -> ControllerConfig:
    """Read the ``[controller]`` table of ``path`` (default: the prototype spec).

    Parameters
    ----------
    path : str or Path, optional
        A linkage spec TOML or a TOML holding only a ``[controller]`` table.
    fallback : bool
        Use the prototype's table when ``path`` has none.

    Raises
    ------
    SpecError
        Naming the field, e.g. ``controller.kp_nm_per_sector``, when a value is missing, of the
        wrong type or out of range, or when a field is unknown.
    """
    table, source = read_table("controller", path, fallback=fallback)
    return controller_config_from_table(table, source)


def controller_config_from_table(table: dict, source: str = "<memory>") -> ControllerConfig:
    """Build a checked :class:`ControllerConfig` from a parsed ``[controller]`` table."""
    r = TableReader(table, "controller", source)
    r.only(FIELD_NAMES)
    return ControllerConfig(
        sampling_time_s=r.number("sampling_time_s", positive=True),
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
        n_detrend_samples=r.integer("n_detrend_samples", minimum=1),
        torque_limit_nm=r.number("torque_limit_nm", positive=True),
        integral_reading=r.choice("integral_reading", INTEGRAL_READINGS),
        derivative_discretisation=r.choice("derivative_discretisation",
                                           DERIVATIVE_DISCRETISATIONS),
        derivative_limit=r.choice("derivative_limit", DERIVATIVE_LIMITS),
        source=source,
    )
