"""`twin export-fmu`: the FMU validates, runs in fmpy as `twin simulate` and `twin step` do, and
its parameters change the physics as they must."""

import csv
import hashlib
import json
import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from model_builder.erls import ErlsPlant, build_erls, modes
from model_builder.errors import PlantStateError
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from twin.cli import main
from twin.fmu.host import FmuPlant
from twin.fmu.interface import PARAMETERS, UNITS, outputs
from twin.loop.configuration import load_configuration
from twin.loop.experiments import RockingTorque, open_loop, run_step
from twin.loop.metrics import step_run_features
from validation.spectra import peak_frequency

T_S = 2e-3


def export(capsys, path, *extra):
    assert main(["export-fmu", str(path), "--json", *extra]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def sensors_fmu(tmp_path_factory):
    """The prototype's FMU with the rig's signals, exported once through the command line."""
    path = tmp_path_factory.mktemp("fmu") / "twin.fmu"
    assert main(["export-fmu", str(path), "--with-sensors", "--json"]) == 0
    return path


def nrmse(y, reference):
    """RMS difference over the reference's range."""
    reference = np.asarray(reference)
    return float(np.sqrt(np.mean((np.asarray(y) - reference) ** 2))
                 / (reference.max() - reference.min()))


def test_the_fmu_validates_and_describes_itself(sensors_fmu):
    """fmpy's validation (schema, names, model structure, start values, causality and
    variability, units) finds nothing; every variable has a description, every Real an SI unit
    declared by its base units; the spec embedded is the prototype's file, named with its
    SHA-256 in the description."""
    assert validate_fmu(str(sensors_fmu)) == []
    with zipfile.ZipFile(sensors_fmu) as zf:
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
        spec_bytes = zf.read("resources/spec.toml")
        record = json.loads(zf.read("resources/export.json"))
    sha256 = hashlib.sha256(DEFAULT_SPEC_PATH.read_bytes()).hexdigest()
    assert hashlib.sha256(spec_bytes).hexdigest() == sha256 == record["spec"]["sha256"]
    assert sha256 in root.get("description") and "spec.toml" in root.get("description")
    cosim = root.find("CoSimulation")
    assert cosim.get("canHandleVariableCommunicationStepSize") == "true"
    assert cosim.get("canGetAndSetFMUstate") == cosim.get("canSerializeFMUstate") == "true"
    units = {u.get("name"): u.find("BaseUnit").attrib for u in root.find("UnitDefinitions")}
    assert units["N.m"] == {"kg": "1", "m": "2", "s": "-2"}
    assert float(units["deg"]["factor"]) == pytest.approx(math.pi / 180.0, rel=1e-15)
    variables = {v.get("name"): v for v in root.find("ModelVariables")}
    expected = {"torque_nm", *(p.name for p in PARAMETERS), *(o.name for o in outputs(True))}
    assert set(variables) == expected
    for name, v in variables.items():
        assert len(v.get("description", "")) > 20, name
        real = v.find("Real")
        if real is not None:
            assert real.get("unit") in UNITS, name
    assert variables["torque_nm"].get("causality") == "input"
    assert variables["alpha0_deg"].find("Real").get("unit") == "deg"
    assert variables["follower_ej_nm2"].get("variability") == "fixed"
    assert variables["rayleigh_mass_1_per_s"].get("variability") == "tunable"
    assert variables["encoder_count"].find("Integer") is not None


def test_open_loop_is_twin_simulate_on_the_same_torque_file(sensors_fmu, tmp_path, capsys):
    """fmpy's input drives the FMU with a torque file's programme (interpolated at each 2 ms
    communication point and held over the step, as `twin simulate` samples it each tick):
    alpha, C1, C3 within 0.1 % NRMSE of `twin simulate --torque-file`.  Both integrate the same
    plant at the same steps, so the difference is round-off, far inside the bound."""
    programme = [(0.0, 0.0), (0.05, 0.25), (0.15, -0.2), (0.25, 0.1), (0.3, 0.1)]
    torque_file = tmp_path / "torque.csv"
    torque_file.write_text("t_s,torque_nm\n" + "".join(f"{t},{u}\n" for t, u in programme))
    out = tmp_path / "simulate"
    assert main(["simulate", "--torque-file", str(torque_file), "--out", str(out)]) == 0
    capsys.readouterr()
    with (out / "simulate.csv").open() as fh:
        rows = np.array([[float(v) for v in row] for row in list(csv.reader(fh))[1:]])
    signal = np.array(programme, dtype=[("time", float), ("torque_nm", float)])
    result = simulate_fmu(str(sensors_fmu), stop_time=0.3, step_size=T_S, output_interval=T_S,
                          input=signal, output=["alpha_rad", "c1_per_m", "c3_per_m"])
    assert len(result) == len(rows) == 151
    assert np.allclose(result["time"], rows[:, 0], atol=1e-12)
    assert abs(rows[-1, 2]) > 0.01                     # the programme moved the crank
    for name, column in (("alpha_rad", 2), ("c1_per_m", 3), ("c3_per_m", 5)):
        assert nrmse(result[name], rows[:, column]) < 1e-3, name


def test_a_step_of_any_size_is_integrated_at_the_plant_s_own_step(sensors_fmu):
    """Communication steps of 0.5, 2 and 3 ms are cut into intervals of at most T = 2 ms (3 ms:
    two of 1.5 ms) and integrated at the plant's 0.5 ms: the same steps under the same held
    torque, so the trajectories agree to round-off at the common instants (every 6 ms)."""
    trajectories = []
    for step in (0.5e-3, 2e-3, 3e-3):
        with FmuPlant(sensors_fmu) as plant:
            plant.reset(0.0)
            n = round(0.144 / step)
            every = round(6e-3 / step)
            alphas = [plant.advance(plant.holding_torque_nm + 0.3, step).alpha_rad
                      for _ in range(n)]
            trajectories.append(np.array(alphas[every - 1::every]))
    assert trajectories[0][-1] > 0.005
    for other in trajectories[1:]:
        assert np.max(np.abs(other - trajectories[1])) < 1e-9


def test_fmu_state_is_saved_restored_and_serialised(sensors_fmu):
    """getFMUstate/setFMUstate (and through the serialised bytes) restore the whole plant:
    the same steps after a restore give the same outputs to the last bit."""
    with FmuPlant(sensors_fmu) as plant:
        plant.reset(0.0)
        fmu = plant.fmu
        for _ in range(23):
            plant.advance(plant.holding_torque_nm + 0.4, T_S)
        saved = fmu.getFMUstate()
        t_saved = plant.t_s
        first = [plant.advance(plant.holding_torque_nm + 0.4, T_S).alpha_rad for _ in range(30)]
        serialised = fmu.serializeFMUstate(saved)
        fmu.setFMUstate(saved)
        plant.t_s = t_saved
        assert [plant.advance(plant.holding_torque_nm + 0.4, T_S).alpha_rad
                for _ in range(30)] == first
        fmu.setFMUstate(fmu.deSerializeFMUstate(serialised))
        plant.t_s = t_saved
        assert [plant.advance(plant.holding_torque_nm + 0.4, T_S).alpha_rad
                for _ in range(30)] == first
        fmu.freeFMUstate(saved)


def test_bad_parameters_are_refused_by_name(sensors_fmu):
    """A parameter out of range is named in the FMU's log and every step is discarded (not
    fmi2Fatal: see FlexibleFourBarTwin.exit_initialization_mode); a fixed parameter set after
    initialisation is ignored with a warning; a torque that is not finite discards the step."""
    with FmuPlant(sensors_fmu, parameters={"coupler_ej_nm2": -1.0}) as plant:
        with pytest.raises(PlantStateError, match="initialisation failed: coupler_ej_nm2: "
                                                  "expected a positive value, got -1.0"):
            plant.reset(0.0)
        with pytest.raises(FMICallException, match="status 2"):        # fmi2Discard
            plant.fmu.doStep(0.0, T_S)
    with FmuPlant(sensors_fmu) as plant:
        plant.reset(0.0)
        plant.fmu.setReal([plant.references["follower_ej_nm2"]], [30.0])
        assert any("follower_ej_nm2 is a fixed parameter: the value 30.0 set after "
                   "initialisation is ignored" in m for m in plant.messages)
        assert plant.real("follower_ej_nm2") == 21.6
        plant.fmu.setReal([plant.references["torque_nm"]], [math.nan])
        with pytest.raises(FMICallException, match="status 2"):        # fmi2Discard
            plant.fmu.doStep(0.0, T_S)
        assert "torque_nm: expected a finite torque (N m), got nan" in plant.messages[-1]


def test_the_step_experiment_through_the_fmu_is_twin_step(sensors_fmu):
    """The project's loop and controller closed around the FMU through fmpy at 2 ms: Table 4's
    features within 0.5 % of `twin step`'s (the compiled loop on the ERLS plant); and the FMU's
    own rig signals are, tick by tick, the frame the loop's signal chain made of its outputs."""
    configuration = load_configuration()
    reference = step_run_features(run_step(configuration))
    frames = []
    with FmuPlant(sensors_fmu) as plant:
        codes = [plant.references[n] for n in ("encoder_count", "adc_c1", "adc_c3")]

        def sink(record):
            frames.append((tuple(plant.fmu.getInteger(codes)),
                           (record.frame.encoder_count, record.frame.adc_c1,
                            record.frame.adc_c3)))

        run = run_step(configuration, plant=plant, sink=sink)
    assert run.status == "completed" and len(run.records) == 751
    through_fmu = step_run_features(run)
    for name, value in vars(reference).items():
        assert getattr(through_fmu, name) == pytest.approx(value, rel=5e-3), name
    assert all(fmu_frame == loop_frame for fmu_frame, loop_frame in frames)
    assert len({f[0][0] for f in frames}) > 100        # the counter did count the step


def test_the_follower_s_stiffness_raises_the_follower_mode_by_its_square_root(sensors_fmu):
    """EJ of the follower x1.1: the follower-dominated mode (99.5 % of its strain energy in the
    follower) rises by sqrt(1.1) within 0.5 %, measured from the spectrum of the FMU's C3 in a
    1.5 s rocking run (the linearised modes give 1.04858 against sqrt(1.1) = 1.04881)."""
    spec = load_spec()
    linear = modes(build_erls(spec), 0.0)
    f_linear = linear.link_frequencies()["follower"]
    programme = RockingTorque(rigid_rate_1_per_s=linear.rigid_rate_1_per_s)
    measured = []
    for factor in (1.0, 1.1):
        ej = spec.follower.flexural_stiffness_nm2 * factor
        with FmuPlant(sensors_fmu, parameters={"follower_ej_nm2": ej}) as plant:
            run = open_loop(plant, programme, 1.5, T_S)
        assert run.status == "completed"
        band = (f_linear * math.sqrt(factor) - 6.0, f_linear * math.sqrt(factor) + 6.0)
        measured.append(peak_frequency(run.t_s, run.rows[:, 5], band))
    assert measured[1] / measured[0] == pytest.approx(math.sqrt(1.1), rel=5e-3)


def test_an_fmu_of_a_spec_the_project_never_saw_runs(capsys, tmp_path):
    """A lab's own linkage (every length x1.2, a stiffer crank, a heavier B, no [controller] or
    [signals] table) exports and runs: its FMU holds its own static equilibrium and moves as
    the ERLS plant of that spec does, to round-off."""
    text = DEFAULT_SPEC_PATH.read_text()
    text = text[:text.index("[controller]")]
    for old, new in (("name = \"trevisani2003\"", "name = \"lab_rig_b\""),
                     ("length_m = 0.3588", "length_m = 0.43056"),
                     ("length_m = 0.3728", "length_m = 0.44736"),
                     ("length_m = 0.5250", "length_m = 0.6300"),
                     ("length_m = 0.6320", "length_m = 0.7584"),
                     ("flexural_stiffness_nm2 = 21.6 ", "flexural_stiffness_nm2 = 35.0 "),
                     ("mass_b_kg = 72.4e-3", "mass_b_kg = 90e-3")):
        assert old in text
        text = text.replace(old, new)
    spec_path = tmp_path / "lab_rig_b.toml"
    spec_path.write_text(text)
    report = export(capsys, tmp_path / "lab.fmu", "--spec", str(spec_path), "--mesh", "2,2,3",
                    "--alpha0", "10")
    assert report["validation_problems"] == [] and report["mesh"] == [2, 2, 3]
    variables = {v.name: v for v in read_model_description(str(tmp_path / "lab.fmu"))
                 .modelVariables}
    assert float(variables["alpha0_deg"].start) == 10.0
    assert float(variables["crank_ej_nm2"].start) == 35.0
    assert "c1_per_m" in variables and "encoder_count" not in variables
    assert report["spec_sha256"] == hashlib.sha256(spec_path.read_bytes()).hexdigest()
    spec = load_spec(spec_path)
    erls = ErlsPlant(spec, (2, 2, 3))
    with FmuPlant(tmp_path / "lab.fmu") as plant:
        run = open_loop(plant, lambda t: 0.2 if t >= 0.05 else 0.0, 0.2, T_S)
    reference = open_loop(erls, lambda t: 0.2 if t >= 0.05 else 0.0, 0.2, T_S)
    assert run.holding_torque_nm == pytest.approx(reference.holding_torque_nm, rel=1e-12)
    assert np.max(np.abs(run.rows[:11, 2])) < 1e-9     # at rest until the torque comes
    assert np.allclose(run.rows[:, 2:], reference.rows[:, 2:], rtol=0, atol=1e-10)
    assert abs(run.rows[-1, 2]) > 1e-3


@pytest.mark.parametrize("argv, problem", [
    (["x.fmu", "--model", "exudyn"], "argument --model: invalid choice: 'exudyn'"),
    (["x.zip"], "OUT.fmu: expected a file name ending in .fmu"),
    (["missing/x.fmu"], "OUT.fmu: expected an existing folder"),
])
def test_bad_export_arguments_are_clear_errors(capsys, tmp_path, monkeypatch, argv, problem):
    monkeypatch.chdir(tmp_path)
    try:
        status = main(["export-fmu", *argv])
    except SystemExit as exc:              # argparse's own refusal of a choice
        status = exc.code
    assert status == 2
    captured = capsys.readouterr()
    assert captured.out == "" and problem in captured.err
    assert not list(tmp_path.iterdir())


@pytest.fixture(scope="module")
def c_host_run(sensors_fmu, tmp_path_factory):
    """tests/fmu_host.c, a master that is not Python (as OMSimulator and Simulink are), built
    with the machine's C compiler and run on the unpacked FMU in a clean environment: only the
    variables docs/fmu.md names for such a host (the interpreter's library preloaded, its home,
    the numba cache)."""
    import os
    import shutil
    import subprocess
    import sys
    import sysconfig
    from fmpy import extract, read_model_description
    folder = tmp_path_factory.mktemp("c-host")
    host = folder / "fmu_host"
    compiler = shutil.which("cc") or shutil.which("gcc")
    assert compiler, "a C compiler (the machine's gcc) is needed for the non-Python host"
    subprocess.run([compiler, "-O1", "-o", str(host), str(Path(__file__).with_name("fmu_host.c")),
                    "-ldl"], check=True, capture_output=True, timeout=120)
    unzipped = extract(str(sensors_fmu), unzipdir=str(folder / "fmu"))
    description = read_model_description(str(sensors_fmu))
    refs = {v.name: v.valueReference for v in description.modelVariables}
    library = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LD_PRELOAD": str(library),
           "PYTHONHOME": sys.base_prefix,
           "NUMBA_CACHE_ROOT": os.environ.get("NUMBA_CACHE_ROOT", "")}
    result = subprocess.run([str(host), unzipped, description.coSimulation.modelIdentifier,
                             description.guid, str(refs["torque_nm"]), str(refs["alpha_rad"]),
                             "0.3", str(T_S), "50"], env=env, capture_output=True, text=True,
                            timeout=600)
    return result


def test_the_fmu_runs_in_a_host_that_embeds_python(sensors_fmu, c_host_run):
    """The FMU starts its own interpreter, finds the project's environment from its export
    record and computes what it computes under fmpy: alpha after 50 steps of +0.3 N m to the
    last digit printed."""
    rows = [line.split() for line in c_host_run.stdout.splitlines()]
    assert len(rows) == 50, c_host_run.stderr[-2000:]
    with FmuPlant(sensors_fmu) as plant:
        plant.reset(0.0)
        expected = [plant.advance(plant.holding_torque_nm + 0.3, T_S).alpha_rad
                    for _ in range(50)]
    assert [float(r[1]) for r in rows] == pytest.approx(expected, rel=1e-15, abs=1e-18)


@pytest.mark.xfail(strict=True, reason="pythonfmu 0.7.0 in a host that is not Python: the "
                   "process aborts when the FMU is terminated or unloaded (glibc 'free(): "
                   "corrupted unsorted chunks'); a 10-line pythonfmu slave importing numpy "
                   "aborts at exit too (docs/fmu.md, Known problems)")
def test_a_host_that_embeds_python_ends_cleanly(c_host_run):
    assert c_host_run.returncode == 0, c_host_run.stderr[-500:]
