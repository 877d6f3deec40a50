"""The script an exported FMU loads first (``twin export-fmu`` copies it into the resources).

pythonfmu's binary puts the FMU's unpacked ``resources`` folder first on ``sys.path``, imports
this module and looks in it for the slave class.  The class needs the project (``twin``,
``model_builder``, ``hil``, ``controller``) and numpy, scipy, numba.  A Python host running the
project's environment (fmpy in its ``.venv``) has them; a tool that embeds Python (OMSimulator,
Simulink) starts a bare interpreter.  This script then adds the site-packages of the environment
named by ``$TWIN_FMU_VENV``, else of the one the FMU was exported from (``export.json``), with
their ``.pth`` files (the project's editable install is found through one).
"""

import json
import os
import site
import sys
from pathlib import Path

VENV_VARIABLE = "TWIN_FMU_VENV"


def add_environment() -> None:
    """Make the project's Python environment importable, or say exactly why it is not."""
    record = json.loads(Path(__file__).with_name("export.json").read_text(encoding="utf-8"))
    prefix = Path(os.environ.get(VENV_VARIABLE) or record["environment"]["prefix"])
    version = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    candidates = [prefix / "lib" / version / "site-packages", prefix / "Lib" / "site-packages"]
    found = [path for path in candidates if path.is_dir()]
    if not found:
        raise ImportError(
            f"the FMU needs the flexible-four-bar-twin environment for {version} "
            f"(exported with Python {record['environment']['python']}); none at {prefix} "
            f"({', '.join(str(p) for p in candidates)} missing): set ${VENV_VARIABLE} to the "
            f"prefix of a virtual environment where the project is installed (docs/fmu.md), "
            f"and start the host with that Python's library")
    for path in found:
        site.addsitedir(str(path))


try:
    import twin.fmu.slave  # noqa: F401  (the project's environment already importable?)
except ModuleNotFoundError:
    add_environment()

from twin.fmu.slave import FlexibleFourBarTwin, hold_entry_namespace  # noqa: E402,F401

hold_entry_namespace(globals())     # pythonfmu 0.7.0 releases one reference per instantiation
