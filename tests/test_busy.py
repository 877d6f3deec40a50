"""``benchmarks/busy.py`` (what ``make test-loaded`` runs the suite beside): its busy processes
end with the command however it ends -- its own exit (whose status is passed on), SIGTERM of
the script (passed on to the command), even SIGKILL of the script (each busy process watches
its parent)."""

from __future__ import annotations

import signal
import subprocess
import sys

import psutil

from cli_process import REPO

BUSY = REPO / "benchmarks" / "busy.py"
GONE_WITHIN_S = 30.0     # generous: stopping is checked, not how fast a loaded machine does it


def start(*command: str) -> tuple[subprocess.Popen, list[psutil.Process]]:
    """``busy.py 2 -- COMMAND`` and, once they run, its two busy processes."""
    proc = subprocess.Popen([sys.executable, str(BUSY), "2", "--", *command],
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    assert "2 busy processes" in line, line
    spinners = []
    for pid in (int(p) for p in line.split("(")[1].split(")")[0].split(", ")):
        try:
            spinners.append(psutil.Process(pid))
        except psutil.NoSuchProcess:       # stopped already (a command that ended at once)
            pass
    return proc, spinners


def test_the_commands_exit_status_is_passed_on_and_no_busy_process_is_left():
    proc, spinners = start(sys.executable, "-c", "import sys; sys.exit(3)")
    assert proc.wait(GONE_WITHIN_S) == 3
    proc.stderr.close()
    assert psutil.wait_procs(spinners, timeout=GONE_WITHIN_S)[1] == []


def test_sigterm_reaches_the_command_and_the_busy_processes_stop():
    proc, spinners = start(sys.executable, "-c", "import time; time.sleep(600)")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(GONE_WITHIN_S) == 128 + signal.SIGTERM     # the command's end, as a shell
    proc.stderr.close()
    assert psutil.wait_procs(spinners, timeout=GONE_WITHIN_S)[1] == []


def test_a_killed_script_leaves_no_busy_process_behind():
    proc, spinners = start(sys.executable, "-c", "import time; time.sleep(600)")
    command = [c for c in psutil.Process(proc.pid).children() if c not in spinners]
    proc.kill()
    proc.wait()
    proc.stderr.close()
    assert psutil.wait_procs(spinners, timeout=GONE_WITHIN_S)[1] == []
    for orphan in command:                  # the command itself is the test's to stop
        try:
            orphan.kill()
        except psutil.NoSuchProcess:
            pass
