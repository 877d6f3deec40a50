"""Everything a run is configured by, read from one spec file and checked as a whole.

A spec file holds the linkage (:mod:`model_builder.spec`), the controller's ``[controller]``
table, the rig's ``[signals]`` table and the lockstep twin's ``[monitor]`` table.  :func:`load_configuration` reads the file once and has
every table checked, so a typo in a table a command does not use is still reported.  A linkage
file without those tables takes them from the prototype (``trevisani2003.toml``), and says so in
``Configuration.sources``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from controller.config import ControllerConfig, controller_config_from_table
from hil.signals import SignalConfig, signal_config_from_table
from model_builder.spec import DEFAULT_SPEC_PATH, LinkageSpec, spec_from_dict
from model_builder.tables import TableReader, read_toml
from twin.divergence import MonitorSettings, monitor_settings_from_table
from twin.observer_gains import ObserverSettings, observer_settings_from_table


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
