"""Everything a run is configured by, read from one spec file and checked as a whole.

A spec file holds the linkage (:mod:`model_builder.spec`), the controller's ``[controller]``
table, the rig's ``[signals]`` table and the lockstep twin's ``[monitor]`` and
``[monitor.observer]`` tables.  :func:`load_configuration` reads the file once and has every
table checked, so a typo in a table a command does not use is still reported.

Defaults have one source, the built-in spec (``model_builder/linkages/trevisani2003.toml``, the
paper's prototype; :func:`model_builder.spec.builtin_table`): a file without ``[controller]`` or
``[signals]`` takes the built-in table whole (and says so in ``Configuration.sources``); a field
that ``[monitor]``, ``[monitor.observer]`` or ``[motor]`` leaves out is the built-in table's.
The dataclasses below declare how each field is read and checked
(:func:`model_builder.tables.table_field`) and hold no values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controller.config import ControllerConfig, controller_config_from_table
from hil.signals import SignalConfig, signal_config_from_table
from model_builder.engines import OBSERVER_MODELS
from model_builder.spec import (DEFAULT_SPEC_PATH, LinkageSpec, builtin_table, optional_table,
                                spec_from_dict)
from model_builder.tables import TableReader, read_table, read_toml, table_field


@dataclass(frozen=True)
class MonitorSettings:
    """Thresholds and windows of the divergence monitor (the spec's ``[monitor]`` table).

    Attributes
    ----------
    learn_s : float
        Seconds at the start of a run from which noise levels are learned.
    mismatch_s : float
        Seconds at the start of a run in which a difference between rig and twin is the twin's
        model (reported once as a ``model-mismatch``), not a fault: the residuals' expected
        values as functions of the pose are learned on them, so they must hold moves to two
        poses (the lockstep reference's 45 deg at 0.1 s and 0 deg at 2.1 s).  Counted in
        frames the twin tracked: a silence or a drive trip pauses the learning (and the
        first seconds' ``learn_s``), it does not cut it short.
    mismatch_tolerance : float
        Relative change of a parameter (a link's EJ, the holding torque) that the mismatch
        report names.
    noise_floor : tuple of float
        Smallest noise level per residual: alpha (sectors), C1, C3 (1/m), torque (N m).
    excitation_memory_s : float
        Decay time of the torque-increment memory that widens the noise levels (s).
    spike_sigma : float
        A single frame beyond this many noise levels is a spike.
    average_ticks : tuple of int
        Frames averaged before the CUSUM, per channel (alpha, C1, C3): the crank angle's whole
        sectors are not averaged; the gauges' oscillating model error is.
    cusum_drift, cusum_threshold : float
        CUSUM parameters in units of the averaged residual's noise level.
    torque_threshold_nm, torque_hold_s : float
        The torque disturbance's departure from its baseline that counts, and how long it must
        last.
    frequency_tolerance : float
        Relative change of a link's vibration frequency (against the learned ratio) that counts.
    classify_s : float
        Evidence gathered after an alarm before the cause is named.
    hold_s : float
        How long the same diagnosis (cause and place) is not reported again; the detectors
        re-arm at once after every event.
    rig_lost_s : float
        Silence of the rig (no valid frame) after which a lockstep run ends as ``rig-lost`` (s).
    """

    learn_s: float = table_field(positive=True)
    mismatch_s: float = table_field(positive=True)
    mismatch_tolerance: float = table_field(positive=True)
    noise_floor: tuple[float, float, float, float] = table_field(
        "numbers", count=4, positive=True, meaning="alpha sectors, C1, C3 1/m, torque N m")
    excitation_memory_s: float = table_field(positive=True)
    spike_sigma: float = table_field(positive=True)
    average_ticks: tuple[int, int, int] = table_field(
        "numbers", count=3, integer=True, minimum=1, maximum=100, meaning="alpha, C1, C3")
    cusum_drift: float = table_field(positive=True)
    cusum_threshold: float = table_field(positive=True)
    torque_threshold_nm: float = table_field(positive=True)
    torque_hold_s: float = table_field(positive=True)
    frequency_tolerance: float = table_field(positive=True)
    classify_s: float = table_field(positive=True)
    hold_s: float = table_field(positive=True)
    rig_lost_s: float = table_field(positive=True)


@dataclass(frozen=True)
class ObserverSettings:
    """How the lockstep twin is built and tuned (the spec's ``[monitor.observer]`` table).

    Attributes
    ----------
    model : str
        The twin's engine: ``"erls"`` (the full ERLS) or ``"erls-modal"`` (the modal ERLS
        twin reduced from it, the spec's ``[mesh] erls_modal_modes`` modes; ``twin run
        --model`` chooses it too).
    mesh : tuple of int
        ERLS elements per link of the twin.  The built-in spec's is the emulator's 2,3,3: both
        engines interpolate the links by cubic Hermite functions on the same elements, so their
        gauge curvatures share the discretisation error (static C3 within 1 ADC count of each
        other, 4 % off the converged value); a real rig calls for a finer mesh.
    max_step_s : float
        Largest integration step of the ERLS twin (s); the modal twin keeps its own (1 ms,
        the step its basis is split for).
    grid_step_deg, grid_margin_deg : float
        Poses of the gain schedule: every ``grid_step_deg`` over the spec's operating range
        widened by ``grid_margin_deg`` on both sides.
    torque_walk_nm_per_sqrt_s : float
        Random-walk intensity of the torque disturbance (how fast ``d`` may change).
    torque_noise_nm : float
        White torque noise per tick (unmodelled torque: friction, ripple).
    force_noise_n : float
        White force noise per elastic DOF per tick (elastic model error).
    gauge_noise_per_m : tuple of float
        Noise of C1 and C3 (1/m RMS) before the ADC; the ADC's and the encoder's quantisation
        are added from the signal chain.
    """

    model: str = table_field("choice", allowed=OBSERVER_MODELS)
    mesh: tuple[int, int, int] = table_field("mesh")
    max_step_s: float = table_field(positive=True)
    grid_step_deg: float = table_field(positive=True)
    grid_margin_deg: float = table_field(minimum=0.0)
    torque_walk_nm_per_sqrt_s: float = table_field(positive=True)
    torque_noise_nm: float = table_field(minimum=0.0)
    force_noise_n: float = table_field(minimum=0.0)
    gauge_noise_per_m: tuple[float, float] = table_field(
        "numbers", count=2, minimum=0.0, meaning="C1, C3 1/m")


def lockstep_settings(data: dict, source: str) -> tuple[MonitorSettings, ObserverSettings]:
    """The ``[monitor]`` and ``[monitor.observer]`` tables of a parsed file: every field
    optional, the built-in spec's where left out.

    Raises
    ------
    SpecError
        Naming the first wrong field.
    """
    top = TableReader(data, "", source)
    monitor = optional_table(top, "monitor")
    observer = TableReader(monitor.table.get("observer", {}), "monitor.observer", source,
                           defaults=builtin_table("monitor.observer"))
    return (read_table(MonitorSettings, monitor, also=("observer",)),
            read_table(ObserverSettings, observer))


@dataclass(frozen=True)
class Configuration:
    """The linkage, the controller and the signal chain of one run.

    Attributes
    ----------
    linkage : LinkageSpec
    controller : ControllerConfig
    signals : SignalConfig
    monitor : MonitorSettings
        The lockstep twin's divergence monitor (``[monitor]``; defaults when absent).
    observer : ObserverSettings
        The lockstep twin's observer (``[monitor.observer]``).
    text : str
        The spec file's text (for the run log's metadata).
    """

    linkage: LinkageSpec
    controller: ControllerConfig
    signals: SignalConfig
    monitor: MonitorSettings
    observer: ObserverSettings
    text: str

    @property
    def sampling_time_s(self) -> float:
        """T, the loop's sampling time (s): ``[controller].sampling_time_s``."""
        return self.controller.sampling_time_s

    @property
    def sources(self) -> dict[str, str]:
        """Which file each part came from."""
        return {"linkage": self.linkage.source, "controller": self.controller.source,
                "signals": self.signals.source}


def load_configuration(path: str | Path | None = None) -> Configuration:
    """Read and check a spec file (default: the prototype).

    Raises
    ------
    SpecError
        Naming the first wrong field of any table.
    """
    path = Path(path) if path is not None else DEFAULT_SPEC_PATH
    data, source = read_toml(path)
    linkage = spec_from_dict(data, source)
    tables = {name: TableReader(data[name], name, source) if name in data
              else builtin_table(name) for name in ("controller", "signals")}
    monitor, observer = lockstep_settings(data, source)
    return Configuration(linkage, controller_config_from_table(tables["controller"]),
                         signal_config_from_table(tables["signals"]), monitor, observer,
                         path.read_text(encoding="utf-8-sig"))
