"""``python -m twin.cli ...`` as a real process of its own, for tests of whole commands."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def twin_command(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """``python -m twin.cli ARGV`` in its own process group, killed whole on a timeout."""
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", *argv], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except BaseException:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
