"""The command line at its edges, as a lab user meets it: the CLI run as a real subprocess.

Each probe asserts the exit status (0 done, 1 check failed / stopped early, 2 bad input, 130
Ctrl-C) and the message a user reads.
"""

import json
import re
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from model_builder.spec import DEFAULT_SPEC_PATH

TWIN = [sys.executable, "-m", "twin.cli"]


def twin(*args: str, env: dict | None = None, timeout: float = 120.0
         ) -> subprocess.CompletedProcess:
    return subprocess.run([*TWIN, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def assert_clear_error(result: subprocess.CompletedProcess, *needles: str) -> None:
    """Exit 2, nothing on stdout, no traceback, every needle in the message."""
    assert result.returncode == 2, result.stderr
    assert result.stdout == ""
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in result.stderr, result.stderr


# --- runs that fail keep what they computed ----------------------------------------------------

def test_simulate_to_the_singular_pose_keeps_the_trajectory(tmp_path):
    out = tmp_path / "D"
    r = twin("simulate", "--torque", "0.5", "--duration", "1", "--out", str(out))
    assert r.returncode == 1
    assert "Traceback" not in r.stderr and "singular" in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "singular" in summary["message"]
    rows = (out / "simulate.csv").read_text().splitlines()
    # Every tick up to the failure is there: the crank got past 140 deg (the ERLS's x_C
    # definition breaks down near q = 145 deg, where dx_C/dq -> 0).
    assert len(rows) - 2 == summary["ticks"] > 100
    assert float(rows[-1].split(",")[2]) > 2.44          # rad, 140 deg
    assert summary["t_end"] < 1.0


def test_a_failed_run_does_not_mix_with_the_previous_one(tmp_path):
    out = tmp_path / "D"
    out.mkdir()
    (out / "summary.json").write_text('{"status": "completed", "stale": true}')
    (out / "old.csv").write_text("t\n")
    r = twin("simulate", "--torque", "0.5", "--duration", "1", "--out", str(out))
    assert r.returncode == 1
    assert sorted(p.name for p in out.iterdir()) == ["run.mcap", "simulate.csv", "summary.json"]
    assert "stale" not in (out / "summary.json").read_text()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]   # no partial left


@pytest.mark.parametrize("make_bad, needle", [
    (lambda tmp: tmp / "a_file", "existing file"),
    (lambda tmp: tmp / "a_file" / "sub", "is a file, not a directory"),
    (lambda tmp: Path("/proc/twin-cannot-write-here"), "cannot create"),
])
def test_a_bad_out_is_refused_before_any_work(tmp_path, make_bad, needle):
    (tmp_path / "a_file").write_text("x")
    # refused before the 100 s run: a command that ran first would not end within the timeout
    r = twin("simulate", "--duration", "100", "--out", str(make_bad(tmp_path)), timeout=60.0)
    assert_clear_error(r, "--out", needle)


# --- Ctrl-C --------------------------------------------------------------------------------------

def _interrupt(args: list[str], after: str, timeout: float = 120.0
               ) -> subprocess.CompletedProcess:
    """Start ``twin args``, send SIGINT once stderr shows ``after``, return the result."""
    proc = subprocess.Popen([*TWIN, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    seen = ""
    deadline = time.monotonic() + timeout
    while after not in seen and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen += line
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, seen + err)


def test_ctrl_c_stops_simulate_cleanly_and_keeps_the_rows(tmp_path):
    out = tmp_path / "D"
    r = _interrupt(["simulate", "--duration", "1000", "--alpha0", "10", "--out", str(out)],
                   "ticks of")
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr and "SystemError" not in r.stderr
    assert "interrupted" in r.stderr and str(out) in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert len((out / "simulate.csv").read_text().splitlines()) == summary["ticks"] + 2


def test_ctrl_c_stops_validate_cleanly(tmp_path):
    out = tmp_path / "V"
    r = _interrupt(["validate", "--quick", "--out", str(out)], "[1/6]")
    assert r.returncode == 130, r.stderr
    assert "Traceback" not in r.stderr and "interrupted" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"


# --- meaningless values --------------------------------------------------------------------------

@pytest.mark.parametrize("args, needles", [
    (["simulate", "--duration", "0"], ["--duration", "'0'"]),
    (["simulate", "--duration", "-1"], ["--duration", "'-1'"]),
    (["simulate", "--duration", "nan"], ["--duration", "finite", "'nan'"]),
    (["simulate", "--torque", "inf"], ["--torque", "finite"]),
    (["simulate", "--torque", "nan"], ["--torque", "finite"]),
    (["simulate", "--torque", "20"], ["--torque", "11 N m"]),
    (["modes", "--count", "-3"], ["--count", "'-3'"]),
    (["modes", "--alpha", "1e9"], ["--alpha", "1e9"]),
    (["modes", "--mesh", "-1,2,2"], ["--mesh", "'-1,2,2'"]),
    (["modes", "--mesh", "100,100,100"], ["--mesh", "[1, 64]"]),
    (["modes", "--mesh", "200,200,200"], ["--mesh", "[1, 64]"]),
])
def test_meaningless_values_are_refused_with_the_argument_and_value(args, needles):
    assert_clear_error(twin(*args), *needles)


def test_an_angle_outside_the_operating_range_is_said(tmp_path):
    r = twin("modes", "--alpha", "60", "--json")
    assert r.returncode == 0
    assert "outside the spec's operating range [0, 45] deg" in r.stderr
    json.loads(r.stdout)


@pytest.mark.slow
def test_a_64_element_mesh_works():
    r = twin("modes", "--mesh", "64,64,64", "--json", "--count", "3")
    assert r.returncode == 0, r.stderr
    coarse = json.loads(twin("modes", "--json", "--count", "3").stdout)
    fine = json.loads(r.stdout)
    # The default 2,3,3 mesh is within 0.3 % of converged (the spec's comment).
    for a, b in zip(coarse["frequencies_hz"], fine["frequencies_hz"]):
        assert abs(a / b - 1) < 3e-3


def test_very_stiff_links_get_a_conditioning_warning(tmp_path):
    text = DEFAULT_SPEC_PATH.read_text()
    stiff = tmp_path / "stiff.toml"
    stiff.write_text(text.replace("flexural_stiffness_nm2 = 21.6", "flexural_stiffness_nm2 = 21.6e12")
                     .replace("axial_stiffness_n = 7.2e6", "axial_stiffness_n = 7.2e18"))
    r = twin("modes", "--spec", str(stiff), "--json")
    assert "ill-conditioned" in r.stderr and "EJ, EA" in r.stderr


# --- bad files ------------------------------------------------------------------------------------

def test_a_binary_spec_is_a_clear_error(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_bytes(bytes(range(256)) * 4)
    assert_clear_error(twin("modes", "--spec", str(path)), str(path), "UTF-8", "binary")


def test_a_spec_typo_in_an_unused_table_is_reported(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(DEFAULT_SPEC_PATH.read_text().replace("adc_bits = 12", "adc_bitz = 12"))
    assert_clear_error(twin("modes", "--spec", str(path)), "signals.adc_bitz", "unknown field")


@pytest.mark.parametrize("content, needles", [
    (b"\x00\xff\xfe binary", ["--torque-file", "UTF-8"]),
    (b"t_s,torque_nm\n0,1\ninf,2\n", ["--torque-file", "line 3", "finite"]),
    (b"t_s,torque_nm\n0,nan\n", ["--torque-file", "line 2", "finite"]),
    (b"# only a comment\n", ["--torque-file", "no data"]),
])
def test_bad_torque_files_are_refused(tmp_path, content, needles):
    path = tmp_path / "torque.csv"
    path.write_bytes(content)
    assert_clear_error(twin("simulate", "--torque-file", str(path)), *needles)


def test_a_spreadsheet_torque_file_is_read_and_its_length_taken(tmp_path):
    path = tmp_path / "torque.csv"
    path.write_bytes("\ufeff# exported\nt_s, torque_nm\n0, 0.1\n 0.2 , 0.1\n".encode("utf-8"))
    r = twin("simulate", "--torque-file", str(path), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["t_end"] == pytest.approx(0.2)
    longer = twin("simulate", "--torque-file", str(path), "--duration", "0.3", "--json")
    assert longer.returncode == 0
    assert "ends at 0.2 s; its last value (0.1 N m) is held to 0.3 s" in longer.stderr


# --- help, version, verdicts ---------------------------------------------------------------------

def test_help_shows_defaults_units_and_what_is_written():
    top = twin("--help").stdout
    assert top.startswith("usage: twin") and "Digital twin of the flexible four-bar" in top
    sim = twin("simulate", "--help").stdout
    assert "(default: 0.0)" in sim and "N m" in sim and "simulate.csv" in sim
    for command in ("validate", "step"):
        assert "writes nothing" in " ".join(twin(command, "--help").stdout.split())
    assert "(default: 6)" in twin("modes", "--help").stdout
    assert twin("--version").stdout.startswith("twin ")


@pytest.mark.slow
def test_the_main_job_exits_1_when_a_check_fails(tmp_path):
    """Links half as stiff lower every frequency by 1/sqrt(2): Table 2 is missed by 29 %."""
    soft = tmp_path / "soft.toml"
    soft.write_text(DEFAULT_SPEC_PATH.read_text().replace("flexural_stiffness_nm2 = 21.6",
                                                          "flexural_stiffness_nm2 = 10.8"))
    r = twin("job", "--spec", str(soft), "--json", "--out", str(tmp_path / "J"))
    assert r.returncode == 1, r.stderr
    summary = json.loads(r.stdout)
    assert summary["checks"]["modes_vs_table2"] is False and summary["passed"] is False


def test_a_cold_jit_cache_is_announced_with_its_expected_duration(tmp_path):
    """Even with --json (a silent wait of minutes looks like a hang), before the compile: the
    command is stopped once it has said so (what the compile then makes is the business of
    every other test)."""
    proc = subprocess.Popen([*TWIN, "modes", "--json"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "NUMBA_CACHE_ROOT": str(tmp_path)})
    try:
        first = proc.stderr.readline()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
    assert re.search(r"compiling the model's machine code .* about \d+ s", first), first
