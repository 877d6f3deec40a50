"""The twin command line: one JSON object on stdout, files in --out, clear errors."""

import csv
import json
import math

import pytest

from model_builder.erls.plant import DEFAULT_STEP_S
from model_builder.spec import load_spec
from twin.cli import main


def run_json(capsys, argv):
    assert main(argv) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_simulate_holds_still_under_the_holding_torque(capsys, tmp_path):
    report = run_json(capsys, ["simulate", "--duration", "0.1", "--json", "--out", str(tmp_path)])
    assert {"t_end", "alpha_end_rad", "wall_time_s", "steps", "status"} <= set(report)
    assert report["status"] == "completed"
    assert report["t_end"] == pytest.approx(0.1)
    assert abs(report["alpha_end_rad"]) < 1e-9        # static equilibrium stays put
    with (tmp_path / "simulate.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "torque_nm", "alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m"]
    assert len(rows) == 1 + 51


def test_simulate_torque_file_is_added_to_the_holding_torque(capsys, tmp_path):
    path = tmp_path / "torque.csv"
    path.write_text("t,torque\n0,0.3\n1,0.3\n")
    by_file = run_json(capsys, ["simulate", "--duration", "0.1", "--json",
                                "--torque-file", str(path)])
    constant = run_json(capsys, ["simulate", "--duration", "0.1", "--json", "--torque", "0.3"])
    assert by_file["alpha_end_rad"] == pytest.approx(constant["alpha_end_rad"], rel=1e-12)
    # +0.3 N m on a crank of ~0.044 kg m^2 effective inertia: alpha ~ 0.3 t^2 / 2J ~ 0.034 rad
    assert 0.02 < constant["alpha_end_rad"] < 0.05


@pytest.mark.parametrize("content, problem", [
    ("time,torque\n0,1\n", "a header naming a column 't_s' or 't'"),
    ("t,torque\n0,abc\n", "line 2: expected numbers"),
    ("t,torque\n1,0\n0,0\n", "line 3: expected times >= 0 and strictly increasing"),
])
def test_bad_torque_file_is_a_clear_error(capsys, tmp_path, content, problem):
    path = tmp_path / "torque.csv"
    path.write_text(content)
    assert main(["simulate", "--torque-file", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert problem in captured.err and "--torque-file" in captured.err


def test_bad_spec_is_a_clear_error(capsys, tmp_path):
    text = load_spec().source
    bad = tmp_path / "bad.toml"
    bad.write_text(open(text).read().replace("length_m = 0.3728", "length_m = -0.3728"))
    assert main(["modes", "--spec", str(bad)]) == 2
    assert "field 'links.crank.length_m': expected a positive number" in capsys.readouterr().err


def test_modes_json_at_45_degrees_locked(capsys):
    report = run_json(capsys, ["modes", "--alpha", "45", "--crank", "locked", "--json"])
    assert report["alpha_deg"] == pytest.approx(45.0) and report["crank"] == "locked"
    assert report["rigid_rate_1_per_s"] is None      # strict JSON: no NaN


def test_main_job_response_frequencies_agree_with_the_modes(capsys, tmp_path):
    # Small rocking about the rest position: the elastic frequencies seen in the response are the
    # linearised modes lowered by the integrator's period error, (omega h)^2 / 12 to leading
    # order (0.47 % for the crank mode at the plant's 0.5 ms step), to within the spectral
    # resolution (~0.1 %).
    summary = run_json(capsys, ["job", "--json", "--out", str(tmp_path)])
    assert summary["status"] == "completed" and summary["passed"]
    links = summary["modes"]["free"]["links"]
    for link, f in summary["open_loop"]["response_frequencies_hz"].items():
        omega_h = 2.0 * math.pi * links[link] * DEFAULT_STEP_S
        assert f == pytest.approx(links[link] * (1.0 - omega_h ** 2 / 12.0), rel=1.5e-3)
    assert max(abs(a) for a in summary["open_loop"]["alpha_range_deg"]) < 5
    assert (tmp_path / "summary.json").exists() and (tmp_path / "step" / "fig5_alpha.png").exists()
