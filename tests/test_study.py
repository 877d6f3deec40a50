"""Parameter studies: spec numbers by TOML path, study files, the task, Dask runs, resume.

The Dask tests share one embedded 2-worker LocalCluster (loopback only).  Every Dask result is
compared with the same runs done serially in this process: bit for bit, on ERLS.
"""

import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil
import pyarrow.parquet as pq
import pytest

from model_builder.errors import ArgumentError, SpecError
from model_builder.spec import DEFAULT_SPEC_PATH
from twin.cli import main
from twin.loop.configuration import load_configuration
from twin.studies.criteria import HYSTERESIS_SECTORS, band_crossings, sustained_oscillation
from twin.studies.document import configuration_from_text, number_at, toml_text, with_numbers
from twin.studies.plan import Experiment, draw_parameters, load_study
from twin.studies.runner import auto_runs_per_task, run_serial, study_client
from twin.studies.store import StudyFolder
from twin.studies.sweep import run_sweep
from twin.studies.task import run_one

REPO = Path(__file__).resolve().parents[1]
FOLLOWER_EJ = REPO / "studies" / "follower-ej.toml"
EJ = "links.follower.flexural_stiffness_nm2"
SPEC_TEXT = DEFAULT_SPEC_PATH.read_text(encoding="utf-8")
DOCUMENT = tomllib.loads(SPEC_TEXT)
VARIABLE = ("wall_time_s",)          # the only column that may differ between two executions


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def rows_by_id(table) -> dict[int, dict]:
    return {r["run_id"]: {k: v for k, v in r.items() if k not in VARIABLE}
            for r in table.to_pylist()}


def same_rows(a: dict, b: dict) -> bool:
    """Equal, NaN equal to NaN (bit for bit otherwise)."""
    if a.keys() != b.keys():
        return False
    return all(x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x)
                          and math.isnan(y)) for x, y in zip(a.values(), (b[k] for k in a)))


# --- spec numbers by path -----------------------------------------------------------------------

def test_the_prototype_document_round_trips_through_toml_text():
    assert tomllib.loads(toml_text(DOCUMENT)) == DOCUMENT
    odd = {"a key": {"x": [1, 2.5, "s\"q"], "t": {"deep": True}}, "inline": [{"k": -1e-5}],
           "empty": {}}
    assert tomllib.loads(toml_text(odd)) == odd


def test_a_number_set_by_path_is_read_by_the_spec_reader():
    document = with_numbers(DOCUMENT, {EJ: 19.44, "controller.kc3_nm2": 75.0,
                                       "sensors.follower_gauge_fraction": 0.45})
    configuration = configuration_from_text(toml_text(document))
    base = load_configuration()
    assert configuration.linkage.follower == replace(base.linkage.follower,
                                                     flexural_stiffness_nm2=19.44)
    assert configuration.linkage.gauge_fractions == (0.4, 0.5, 0.45)
    assert configuration.controller.kc3_nm2 == 75.0
    assert configuration.linkage.crank == base.linkage.crank
    assert number_at(DOCUMENT, EJ) == 21.6          # the original is not changed


@pytest.mark.parametrize("path, match", [
    ("links.follower.EJ", r"links\.follower\.EJ.*no 'EJ' in links\.follower"),
    ("drive.torque_gain", r"drive\.torque_gain.*rig-profile table"),
    ("links.crank", r"expected the path of a number, got a table"),
    ("name", r"expected the path of a number, got a str"),
])
def test_an_unknown_or_non_number_path_is_refused_naming_it(path, match):
    with pytest.raises(SpecError, match=match):
        with_numbers(DOCUMENT, {path: 1.0})


def test_a_value_the_spec_reader_refuses_names_the_field():
    with pytest.raises(SpecError, match=r"joints\.mass_b_kg.*expected a number >= 0"):
        configuration_from_text(toml_text(with_numbers(DOCUMENT, {"joints.mass_b_kg": -0.01})))


# --- study files --------------------------------------------------------------------------------

def test_the_follower_ej_study_is_a_16_run_grid_over_ten_percent():
    study = load_study(FOLLOWER_EJ)
    runs = study.runs()
    assert study.n_runs == len(runs) == 16
    assert [r.run_id for r in runs] == list(range(16))
    values = np.array([r.values()[EJ] for r in runs])
    np.testing.assert_allclose(values, 21.6 * (1.0 + np.linspace(-0.1, 0.1, 16)), rtol=1e-15)
    assert study.experiment == Experiment(kind="step", engine="erls", mesh=(2, 3, 3))


def test_a_grid_runs_every_combination_in_product_order(tmp_path):
    path = write(tmp_path, "g.toml", f"""name = "g"
[experiment]
kind = "modes"
[parameters."{EJ}"]
values = [20.0, 22.0]
[parameters."joints.mass_b_kg"]
range = [0.06, 0.08]
n = 3
""")
    runs = load_study(path).runs()
    assert [tuple(r.values().values()) for r in runs] == [
        (a, b) for a in (20.0, 22.0) for b in (0.06, 0.07, 0.08)]


def test_monte_carlo_draws_are_seeded_and_each_row_seed_reproduces_its_values(tmp_path):
    text = f"""name = "mc"
[sampling]
method = "monte_carlo"
seed = 7
n_runs = 20
[parameters."{EJ}"]
distribution = "uniform"
relative = [-0.1, 0.1]
[parameters."damping.mass_proportional_1_per_s"]
distribution = "normal"
relative_std = 0.2
"""
    study = load_study(write(tmp_path, "mc.toml", text))
    runs = study.runs()
    assert runs == load_study(write(tmp_path, "mc2.toml", text)).runs()
    ej = np.array([r.values()[EJ] for r in runs])
    assert np.all((ej >= 19.44) & (ej <= 23.76)) and np.ptp(ej) > 1.0
    assert len({r.seed for r in runs}) == 20
    for r in runs:
        assert draw_parameters(study.parameters, r.seed) == r.parameters
    other = load_study(write(tmp_path, "mc3.toml", text.replace("seed = 7", "seed = 8")))
    assert other.runs()[0].parameters != runs[0].parameters


@pytest.mark.parametrize("body, match", [
    ('colour = 1\n[parameters."x.y"]\nvalues = [1]', r"field 'colour': unknown field"),
    ('[parameters."links.follower.ej"]\nvalues = [1.0]',
     r"parameters\.\"links\.follower\.ej\".*no 'ej' in links\.follower"),
    ('[parameters."drive.coulomb_friction_nm"]\nvalues = [0.01]', r"rig-profile table"),
    (f'[parameters."{EJ}"]\nvalues = [20.0]\nrelative = [-0.1, 0.1]\nn = 3',
     r"exactly one of values, range, relative"),
    (f'[parameters."{EJ}"]\nrange = [22.0, 20.0]\nn = 3', r"low <= high"),
    (f'[sampling]\nmethod = "monte_carlo"\n[parameters."{EJ}"]\ndistribution = "uniform"\n'
     'relative = [-0.1, 0.1]', r"sampling\.n_runs': is missing"),
    (f'[sampling]\nmethod = "monte_carlo"\nn_runs = 3\n[parameters."{EJ}"]\n'
     'distribution = "normal"', r"exactly one of std, relative_std"),
    ('[parameters."signals.adc_bits"]\nrange = [10, 14]\nn = 3',
     r"signals\.adc_bits': expected an integer, got float"),
    ('[experiment]\nengine = "abaqus"\n[parameters."x"]\nvalues = [1]',
     r"experiment\.engine': expected one of 'erls', 'erls-modal', 'exudyn'"),
])
def test_a_bad_study_file_is_refused_naming_the_field(tmp_path, body, match):
    with pytest.raises(SpecError, match=match):
        load_study(write(tmp_path, "bad.toml", f'name = "bad"\n{body}\n'))


def test_a_study_name_that_is_not_a_folder_name_is_refused(tmp_path):
    with pytest.raises(SpecError, match=r"field 'name': expected letters"):
        load_study(write(tmp_path, "n.toml", f'name = "../up"\n[parameters."{EJ}"]\n'
                                             'values = [20.0]\n'))


# --- the task -----------------------------------------------------------------------------------

def test_a_run_the_model_cannot_make_is_a_failed_row_not_an_exception():
    refused = run_one(Experiment(modes=False), SPEC_TEXT, {"joints.mass_b_kg": -0.01}, 0)
    assert refused["status"] == "failed" and "joints.mass_b_kg" in refused["message"]
    # 0.5 N m cannot hold the linkage against gravity: it falls to the ERLS singular pose.
    fallen = run_one(Experiment(modes=False), SPEC_TEXT, {"controller.torque_limit_nm": 0.5}, 0)
    assert fallen["status"] == "failed" and "singular" in fallen["message"]
    assert 0.0 < fallen["t_end_s"] < 1.5 and math.isnan(fallen["settling_time_s"])


def test_limit_cycle_criterion_against_synthetic_signals():
    t = np.arange(0.0, 1.5 + 1e-9, 2e-3)
    hunting = 5.0 * np.sin(2 * np.pi * 8.0 * t)                      # 5 sectors, 8 Hz
    assert sustained_oscillation(t, hunting, HYSTERESIS_SECTORS)
    assert not sustained_oscillation(t, hunting * np.exp(-(t - 1.0).clip(0) / 0.03),
                                     HYSTERESIS_SECTORS)                 # dies out
    assert not sustained_oscillation(t, 100.0 * (1.0 - t), HYSTERESIS_SECTORS)   # creep
    dither = np.round(0.9 * np.sin(2 * np.pi * 30.0 * t))           # +-1 sector quantisation
    assert not sustained_oscillation(t, 4000.0 + dither, HYSTERESIS_SECTORS)
    assert band_crossings(np.array([0.0, 3.0, 1.0, -3.0, -1.0, 3.0]), 2.0) == 2


def test_runs_per_task_batches_big_studies_and_spreads_small_ones():
    assert auto_runs_per_task(16, 2) == 1
    assert auto_runs_per_task(1000, 2) == 16
    assert auto_runs_per_task(1000, 64) == 5        # the scheduler's pace, not the balance


# --- on Dask ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def client():
    with study_client(None, 2) as c:
        yield c


@pytest.fixture(scope="module")
def study():
    return load_study(FOLLOWER_EJ)


@pytest.fixture(scope="module")
def serial(study):
    return {r["run_id"]: {k: v for k, v in r.items() if k not in VARIABLE}
            for r in run_serial(study.experiment, study.spec_text, study.spec_sha256,
                                study.runs())}


@pytest.fixture(scope="module")
def swept(client, study, tmp_path_factory):
    with StudyFolder(tmp_path_factory.mktemp("sweep") / "out", study) as folder:
        execution, skipped = run_sweep(study, folder, client)
        return execution, skipped, folder.read()


def test_the_embedded_cluster_listens_on_loopback_only(client):
    assert client.scheduler.address.startswith("tcp://127.0.0.1:")
    assert client.dashboard_link.startswith("http://127.0.0.1:")
    me = psutil.Process()
    listening = [c.laddr.ip for p in [me, *me.children(recursive=True)]
                 for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert listening and all(ip.startswith("127.") for ip in listening)


def test_a_dask_sweep_equals_the_same_runs_done_serially_bit_for_bit(swept, serial):
    execution, skipped, table = swept
    assert skipped == 0 and not execution.lost and execution.n_done == 16
    got = rows_by_id(table)
    assert sorted(got) == list(range(16))
    assert all(same_rows(got[i], serial[i]) for i in range(16))
    assert {r["status"] for r in got.values()} == {"ok"}
    assert {r["spec_sha256"] for r in got.values()} == {load_study(FOLLOWER_EJ).spec_sha256}


def test_the_follower_mode_scales_as_the_square_root_of_its_ej(swept):
    """The follower's mode -- the one whose strain energy lies mostly in the follower -- goes as
    sqrt(EJ) when only the follower's EJ changes (its mass and the other links unchanged)."""
    rows = swept[2].to_pylist()
    ej = np.array([r[EJ] for r in rows])
    f = np.array([r["follower_mode_hz"] for r in rows])
    ratio = f / np.sqrt(ej)
    assert np.ptp(ej) / ej.mean() > 0.19
    assert ratio.max() / ratio.min() - 1.0 < 0.005
    assert all(r["mode_1_link"] == "follower" and r["mode_1_share"] > 0.9 for r in rows)
    assert all(r["mode_1_hz"] == r["follower_mode_hz"] for r in rows)


def test_a_worker_killed_mid_study_loses_no_row_and_duplicates_none(client, study, serial,
                                                                    tmp_path):
    pids = list(client.run(os.getpid).values())
    killed = []

    def kill_once(rows) -> None:
        if not killed:
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    with StudyFolder(tmp_path / "out", study) as folder:
        execution, _ = run_sweep(study, folder, client, on_rows=kill_once)
        parts = [r for p in sorted(folder.parts.glob("part-*.parquet"))
                 for r in pq.read_table(p).to_pylist()]
        table = folder.read()
    assert killed and not execution.lost
    assert sorted(r["run_id"] for r in parts) == list(range(16))      # once each
    got = rows_by_id(table)
    assert all(same_rows(got[i], serial[i]) for i in range(16))
    deadline = time.monotonic() + 10.0                                  # the nanny replaces it
    while len(client.scheduler_info()["workers"]) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert killed[0] not in client.run(os.getpid).values()


def test_resume_after_an_interrupted_client_runs_only_the_missing_rows(client, study, serial,
                                                                       tmp_path):
    seen: list[int] = []

    def stop() -> bool:
        return len(seen) >= 3

    with StudyFolder(tmp_path / "out", study) as folder:
        first, _ = run_sweep(study, folder, client, stop=stop,
                             on_rows=lambda rows: seen.extend(r["run_id"] for r in rows))
        done = folder.finished_ids()
    assert first.interrupted and 3 <= len(done) < 16
    again: list[int] = []
    with StudyFolder(tmp_path / "out", study) as folder:
        second, skipped = run_sweep(study, folder, client,
                                    on_rows=lambda rows: again.extend(r["run_id"] for r in rows))
        got = rows_by_id(folder.read())
    assert skipped == len(done)
    assert sorted(again) == sorted(set(range(16)) - done)
    assert all(same_rows(got[i], serial[i]) for i in range(16))


def test_a_folder_of_another_plan_or_in_use_is_refused(study, tmp_path):
    other = replace(study, n_runs=8, parameters=(replace(study.parameters[0],
                                                         values=study.parameters[0].values[:8]),))
    with StudyFolder(tmp_path / "out", study):
        with pytest.raises(ArgumentError, match="being written by another"):
            StudyFolder(tmp_path / "out", study)
    with pytest.raises(ArgumentError, match="holds the results of another plan"):
        StudyFolder(tmp_path / "out", other)
    (tmp_path / "stray").mkdir()
    write(tmp_path / "stray", "notes.txt", "")
    with pytest.raises(ArgumentError, match="not empty and holds no study"):
        StudyFolder(tmp_path / "stray", study)


# --- the command --------------------------------------------------------------------------------

def modes_study(tmp_path: Path, n: int = 6) -> Path:
    return write(tmp_path, "modes.toml", f"""name = "modes-grid"
[experiment]
kind = "modes"
[execution]
runs_per_task = 1
[parameters."{EJ}"]
relative = [-0.05, 0.05]
n = {n}
""")


def test_twin_sweep_writes_results_and_figures_and_resumes(tmp_path, capsys):
    path, out = modes_study(tmp_path), tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "completed" and summary["statuses"]["ok"] == 6
    assert summary["n_run_now"] == 6 and summary["n_skipped"] == 0
    assert summary["elasticities"][EJ]["mode_1_hz"] == pytest.approx(0.5, abs=0.005)
    # a grid over one parameter: the features against it, no histogram of a grid
    for name in ("results.parquet", "summary.json",
                 f"figures/against_{EJ.replace('.', '-').replace('_', '-')}.png"):
        assert (out / name).is_file()
    assert not (out / "figures" / "histograms.png").exists()
    assert main(["sweep", str(path), "--out", str(out), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["n_run_now"] == 0 and again["n_skipped"] == 6 and again["n_rows"] == 6


def test_twin_sweep_model_replaces_the_studys_engine_and_is_part_of_its_plan(tmp_path,
                                                                            capsys):
    """``--model erls-modal``: every run on the modal ERLS twin, whose follower mode scales as
    the full ERLS's (sqrt(EJ), elasticity 1/2); the folder then belongs to that engine's plan,
    and the same study on the ERLS is refused there."""
    path, out = modes_study(tmp_path), tmp_path / "out"
    assert main(["sweep", str(path), "--model", "erls-modal", "--out", str(out),
                 "--workers", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["status"] == "completed" and summary["statuses"]["ok"] == 6
    assert summary["elasticities"][EJ]["mode_1_hz"] == pytest.approx(0.5, abs=0.005)
    assert main(["sweep", str(path), "--out", str(out), "--json"]) == 2
    assert "plan" in capsys.readouterr().err


def test_twin_sweep_refuses_a_bad_study_before_any_work(tmp_path, capsys):
    path = write(tmp_path, "bad.toml", 'name = "b"\n[parameters."links.follower.ej"]\n'
                                       'values = [1.0]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "links.follower.ej" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_ctrl_c_of_the_command_keeps_finished_rows_and_a_rerun_runs_only_the_rest(tmp_path,
                                                                                 client):
    """A real ``twin sweep`` gets a terminal's Ctrl-C (SIGINT to its whole process group, the
    workers too) once rows exist: it ends with status 130 and an ``interrupted`` summary, no
    worker prints a traceback, and the resumed study runs exactly the missing runs."""
    path = write(tmp_path, "long.toml", FOLLOWER_EJ.read_text().replace(
        'seed = 2003', 'seed = 2003\n[execution]\nruns_per_task = 1').replace(
        "n = 16", "n = 40"))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "twin.cli", "sweep", str(path), "--out",
                             str(out), "--workers", "1", "--json"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        while not list(out.glob("parts/part-*.parquet")) and time.monotonic() < deadline:
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr
    summary = json.loads(stdout)
    assert summary["status"] == "interrupted" and 1 <= summary["n_rows"] < 40
    study = load_study(path)
    with StudyFolder(out, study) as folder:
        done = folder.finished_ids()
        ran: list[int] = []
        _, skipped = run_sweep(study, folder, client,
                               on_rows=lambda rows: ran.extend(r["run_id"] for r in rows))
        assert folder.read().num_rows == 40
    assert skipped == len(done) == summary["n_rows"]
    assert sorted(ran) == sorted(set(range(40)) - done)


def test_a_failed_heartbeat_while_the_cluster_closes_is_one_line_not_a_traceback():
    """The worker's log of a heartbeat that met the closed scheduler keeps the error, drops
    the traceback (seen on Ctrl-C of a sweep under load)."""
    from twin.studies.worker_setup import HEARTBEAT_FAILURE, QuietHeartbeat

    try:
        raise OSError("Stream is closed")
    except OSError:
        record = logging.LogRecord("distributed.worker", logging.ERROR, __file__, 0,
                                   HEARTBEAT_FAILURE, None, sys.exc_info())
    assert QuietHeartbeat().filter(record)
    assert record.exc_info is None
    assert "Traceback" not in logging.Formatter().format(record)
    assert "OSError: Stream is closed" in record.getMessage()


# --- figures by the study's shape ---------------------------------------------------------------

@pytest.mark.parametrize("path, words", [
    (EJ, "follower flexural stiffness EJ (N m\u00b2)"),
    ("links.crank.mass_kg", "crank mass (kg)"),
    ("joints.mass_c_kg", "bearing mass at C (kg)"),
    ("controller.kd_nm_s_per_sector", "Kd (N m s/sector)"),
    ("damping.mass_proportional_1_per_s", "mass-proportional damping \u03b2 (1/s)"),
])
def test_parameters_are_labelled_in_words_with_units(path, words):
    from twin.studies.figures import parameter_label
    assert parameter_label(path) == words


def _modes_table(study, f1_hz):
    """A results table of a modes study: mode 1 the follower's, as given per run."""
    import pyarrow as pa
    from twin.studies.task import FEATURES
    runs = study.runs()
    columns = {p: [dict(r.parameters)[p] for r in runs] for p in study.parameter_paths}
    columns.update({f: [math.nan] * len(runs) for f in FEATURES})     # what a step would fill
    columns.update({"status": ["ok"] * len(runs), "mode_1_hz": list(f1_hz),
                    "mode_1_link": ["follower"] * len(runs)})
    return pa.table(columns)


@pytest.mark.parametrize("sampling, expected", [
    ('method = "grid"\n[parameters."{EJ}"]\nrelative = [-0.1, 0.1]\nn = 5\n',
     {"against_links-follower-flexural-stiffness-nm2.png"}),
    ('method = "grid"\n[parameters."{EJ}"]\nrelative = [-0.1, 0.1]\nn = 3\n'
     '[parameters."joints.mass_c_kg"]\nrelative = [-0.1, 0.1]\nn = 2\n', {"heat_maps.png"}),
    ('method = "monte_carlo"\nn_runs = 8\n[parameters."{EJ}"]\ndistribution = "uniform"\n'
     'relative = [-0.1, 0.1]\n', {"histograms.png",
                                  "scatter_links-follower-flexural-stiffness-nm2.png"}),
])
def test_figures_follow_the_study_shape_histograms_only_for_random_draws(tmp_path, sampling,
                                                                         expected):
    from twin.studies.figures import study_figures
    path = write(tmp_path, "s.toml", 'name = "s"\n[experiment]\nkind = "modes"\n[sampling]\n'
                 + sampling.replace("{EJ}", EJ))
    study = load_study(path)
    ej = np.array([dict(r.parameters)[EJ] for r in study.runs()])
    table = _modes_table(study, 35.7 * np.sqrt(ej / 21.6))
    files = study_figures(study, table, {"mode_1_hz": 35.7}, tmp_path)
    assert {p.name for p in files} == expected
    assert all(p.stat().st_size > 10_000 for p in files)
