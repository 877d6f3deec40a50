"""Everything a run is configured by, read from one spec file and checked as a whole.

A spec file holds the linkage (:mod:`model_builder.spec`), the controller's ``[controller]``
table, the rig's ``[signals]`` table and the lockstep twin's ``[monitor]`` table.  :func:`load_configuration` reads the file once and has
every table checked, so a typo in a table a command does not use is still reported.  A linkage
file without those tables takes them from the prototype (``trevisani2003.toml``), and says so in
``Configuration.sources``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from controller.config import ControllerConfig, controller_config_from_table
from hil.signals import SignalConfig, signal_config_from_table
from model_builder.spec import DEFAULT_SPEC_PATH, LinkageSpec, spec_from_dict
from model_builder.tables import TableReader, read_toml


@dataclass(frozen=True)
class MonitorSettings:
    """Thresholds and windows of the divergence monitor (the spec's ``[monitor]`` table).

    Attributes
    ----------
    learn_s : float
        Seconds at the start of a run from which noise levels and baselines are learned.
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
        How long the channels of an event raise no new alarm.
    """

    learn_s: float = 1.0
    noise_floor: tuple[float, float, float, float] = (0.5, 1e-4, 5e-5, 0.005)
    excitation_memory_s: float = 0.03
    spike_sigma: float = 25.0
    average_ticks: tuple[int, int, int] = (1, 8, 8)
    cusum_drift: float = 1.0
    cusum_threshold: float = 60.0
    torque_threshold_nm: float = 0.06
    torque_hold_s: float = 0.05
    frequency_tolerance: float = 0.03
    classify_s: float = 0.15
    hold_s: float = 2.5


def monitor_settings_from_table(r: TableReader) -> MonitorSettings:
    """Read the scalar fields of a ``[monitor]`` table (every field optional)."""
    d = MonitorSettings()
    names = [f for f in asdict(d) if f not in ("noise_floor", "average_ticks")]
    r.only([*names, "noise_floor", "average_ticks", "observer"])
    values = {}
    for name in names:
        default = getattr(d, name)
        if isinstance(default, int):
            values[name] = r.integer(name, minimum=1, default=default)
        else:
            values[name] = r.number(name, positive=True, default=default)
    floor = r.value("noise_floor", list, list(d.noise_floor))
    if len(floor) != 4 or not all(isinstance(v, (int, float)) and v > 0 for v in floor):
        raise r.error("noise_floor", f"expected four positive levels (alpha sectors, C1, C3 "
                      f"1/m, torque N m), got {floor!r}")
    ticks = r.value("average_ticks", list, list(d.average_ticks))
    if len(ticks) != 3 or not all(isinstance(v, int) and 1 <= v <= 100 for v in ticks):
        raise r.error("average_ticks", f"expected three frame counts in [1, 100] (alpha, C1, "
                      f"C3), got {ticks!r}")
    return MonitorSettings(noise_floor=tuple(float(v) for v in floor),
                           average_ticks=tuple(ticks), **values)


OBSERVER_MODELS = ("erls", "erls-modal")
"""The engines a lockstep twin can run on."""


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
        ERLS elements per link of the twin.  The default equals the emulator's 2,3,3 mesh: both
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

    model: str = "erls"
    mesh: tuple[int, int, int] = (2, 3, 3)
    max_step_s: float = 5e-4
    grid_step_deg: float = 5.0
    grid_margin_deg: float = 25.0
    torque_walk_nm_per_sqrt_s: float = 0.5
    torque_noise_nm: float = 0.01
    force_noise_n: float = 0.005
    gauge_noise_per_m: tuple[float, float] = (1e-4, 1e-4)


def observer_settings_from_table(r: TableReader) -> ObserverSettings:
    """Read a ``[monitor.observer]`` table (every field optional, defaults above)."""
    d = ObserverSettings()
    r.only([f for f in asdict(d)])
    mesh = r.mesh("mesh") if r.has("mesh") else d.mesh
    noise = r.value("gauge_noise_per_m", list, list(d.gauge_noise_per_m))
    if len(noise) != 2 or not all(isinstance(v, (int, float)) and v >= 0 for v in noise):
        raise r.error("gauge_noise_per_m", f"expected two noise levels >= 0 (C1, C3), "
                      f"got {noise!r}")
    return ObserverSettings(
        model=r.choice("model", OBSERVER_MODELS, default=d.model),
        mesh=mesh,
        max_step_s=r.number("max_step_s", positive=True, default=d.max_step_s),
        grid_step_deg=r.number("grid_step_deg", positive=True, default=d.grid_step_deg),
        grid_margin_deg=r.number("grid_margin_deg", minimum=0.0, default=d.grid_margin_deg),
        torque_walk_nm_per_sqrt_s=r.number("torque_walk_nm_per_sqrt_s", positive=True,
                                           default=d.torque_walk_nm_per_sqrt_s),
        torque_noise_nm=r.number("torque_noise_nm", minimum=0.0, default=d.torque_noise_nm),
        force_noise_n=r.number("force_noise_n", minimum=0.0, default=d.force_noise_n),
        gauge_noise_per_m=(float(noise[0]), float(noise[1])))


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
    tables = {}
    for name in ("controller", "signals"):
        if name in data:
            tables[name] = TableReader(data[name], name, source)
        else:
            fallback, fallback_source = read_toml(DEFAULT_SPEC_PATH)
            tables[name] = TableReader(fallback[name], name, fallback_source)
    monitor = TableReader(data.get("monitor", {}), "monitor", source)
    observer = (monitor.sub("observer") if monitor.has("observer")
                else TableReader({}, "monitor.observer", source))
    return Configuration(linkage, controller_config_from_table(tables["controller"]),
                         signal_config_from_table(tables["signals"]),
                         monitor_settings_from_table(monitor),
                         observer_settings_from_table(observer),
                         path.read_text(encoding="utf-8-sig"))
