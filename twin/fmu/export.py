"""Build the FMU: the spec, the export record and the entry script packed by pythonfmu, checked
by fmpy.

The FMU is written next to its destination under a temporary name and renamed into place when
it is complete, so an interrupted export leaves no half-written FMU.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

from model_builder.errors import ArgumentError
from model_builder.jit import ROOT_DIR, source_hash
from model_builder.link_mesh import check_mesh
from twin import package_version
from twin.fmu.slave import EXPORT_FILE, SPEC_FILE
from twin.loop.configuration import Configuration

ENTRY_SCRIPT = Path(__file__).with_name("entry.py")
ENTRY_MODULE = "flexible_four_bar_twin_fmu"
RECORD_FORMAT = 1
RUNTIME_PACKAGES = ("numpy", "scipy", "numba", "llvmlite", "pythonfmu")


@dataclass(frozen=True)
class ExportedFmu:
    """What :func:`export_fmu` wrote.

    Attributes
    ----------
    path : Path
        The FMU.
    spec_sha256 : str
        SHA-256 (hex) of the embedded spec file's bytes.
    record : dict
        The export record embedded as ``resources/export.json``.
    problems : tuple of str
        What fmpy's validation of the FMU reported (empty: none).
    """

    path: Path
    spec_sha256: str
    record: dict
    problems: tuple[str, ...]


def export_fmu(destination: Path, configuration: Configuration, *,
               mesh: tuple[int, int, int] | None = None, with_sensors: bool = False,
               alpha0_deg: float = 0.0) -> ExportedFmu:
    """Write the FMI 2.0 co-simulation FMU of ``configuration``'s ERLS plant to ``destination``.

    Parameters
    ----------
    destination : Path
        The ``.fmu`` file to write (replaced if it exists); its folder must exist.
    configuration : Configuration
        The checked spec; its file is embedded byte for byte.
    mesh : tuple of int, optional
        ERLS elements per link (default: the spec's ``[mesh] erls_elements``).
    with_sensors : bool
        Also output the rig's signals (encoder counter after the drive's low-pass, ADC codes).
    alpha0_deg : float
        Start value of the ``alpha0_deg`` parameter (deg).

    Raises
    ------
    ArgumentError
        If ``destination`` does not end in ``.fmu`` or its folder does not exist.
    """
    destination = Path(destination)
    if destination.suffix != ".fmu":
        raise ArgumentError("OUT.fmu", f"expected a file name ending in .fmu, got {destination}")
    if not destination.parent.is_dir():
        raise ArgumentError("OUT.fmu", f"expected an existing folder for the FMU, got "
                            f"{destination.parent}")
    spec = configuration.linkage
    mesh = check_mesh(mesh if mesh is not None else spec.erls_mesh, "--mesh")
    spec_bytes = Path(spec.source).read_bytes()
    sha256 = hashlib.sha256(spec_bytes).hexdigest()
    record = export_record(configuration, Path(spec.source).name, sha256, mesh, with_sensors,
                           alpha0_deg)
    from pythonfmu import FmuBuilder
    with tempfile.TemporaryDirectory(prefix="twin-fmu-") as scratch:
        folder = Path(scratch)
        script = folder / f"{ENTRY_MODULE}.py"
        shutil.copyfile(ENTRY_SCRIPT, script)
        (folder / SPEC_FILE).write_bytes(spec_bytes)
        (folder / EXPORT_FILE).write_text(json.dumps(record, indent=2), encoding="utf-8")
        partial = destination.with_name(f".{destination.stem}.partial.fmu")
        try:
            FmuBuilder.build_FMU(script, dest=partial,
                                 project_files=[folder / SPEC_FILE, folder / EXPORT_FILE],
                                 canGetAndSetFMUstate=True, canSerializeFMUstate=True)
            os.replace(partial, destination)
        finally:
            partial.unlink(missing_ok=True)
            # pythonfmu imports the entry script from its folder and leaves both behind.
            sys.modules.pop(ENTRY_MODULE, None)
            if str(folder) in sys.path:
                sys.path.remove(str(folder))
    return ExportedFmu(destination, sha256, record, tuple(validate(destination)))


def export_record(configuration: Configuration, spec_name: str, sha256: str,
                  mesh: tuple[int, int, int], with_sensors: bool, alpha0_deg: float) -> dict:
    """The ``export.json`` of an FMU: what it models and the environment it was built in."""
    spec = configuration.linkage
    mesh_text = ",".join(map(str, mesh))
    signals = ", the rig's signals" if with_sensors else ""
    project = {"version": package_version(), "source_hash": source_hash(),
               "git_commit": _git_commit()}
    return {
        "format": RECORD_FORMAT,
        "model": "erls",
        "mesh": list(mesh),
        "with_sensors": with_sensors,
        "alpha0_deg": alpha0_deg,
        "spec": {"file": spec_name, "sha256": sha256, "name": spec.name,
                 "exported_from": str(spec.source),
                 "tables_from_prototype": [t for t, source in _table_sources(configuration)
                                           if source != spec.source]},
        "project": project,
        "environment": {"python": platform.python_version(), "prefix": sys.prefix,
                        "platform": f"{platform.system()}-{platform.machine()}",
                        "packages": {name: version(name) for name in RUNTIME_PACKAGES}},
        "description": (f"ERLS twin of the flexible four-bar '{spec.name}' (Trevisani 2003), "
                        f"mesh {mesh_text}{signals}; spec {spec_name} (resources/{SPEC_FILE}) "
                        f"sha256 {sha256}; flexible-four-bar-twin {project['version']}"),
    }


def _table_sources(configuration: Configuration) -> list[tuple[str, str]]:
    return [("controller", configuration.controller.source),
            ("signals", configuration.signals.source)]


def _git_commit() -> str | None:
    """The project checkout's commit (with ``-dirty`` when it has changes), if it is one."""
    try:
        head = subprocess.run(["git", "-C", str(ROOT_DIR), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10, check=True)
        status = subprocess.run(["git", "-C", str(ROOT_DIR), "status", "--porcelain",
                                 "--untracked-files=no"], capture_output=True, text=True,
                                timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("-dirty" if status.stdout.strip() else "")


def validate(path: Path) -> list[str]:
    """fmpy's validation of an FMU's model description: the problems found (none: empty)."""
    from fmpy.validation import validate_fmu
    return list(validate_fmu(str(path)))
