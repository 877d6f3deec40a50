"""The emulated rig: its modes against Table 2, the drive's safe state, friction, faults acting
physically, determinism, the one signal chain, and observe mode."""

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import curve_fit

from controller.config import load_controller_config
from controller.scheme import PaperController
from hil.emulated_rig import EmulatedRig, OnboardController
from hil.faults import FaultError, parse_faults
from hil.rig_modes import (fit_stiffness_scales, integrator_frequency_ratio, played_frequencies,
                           rig_frequencies)
from hil.rig_profile import (DEFAULT_PROFILE_PATH, load_rig_profile, motor_friction, rig_spec,
                             rig_spec_text, with_ej_scaled)
from hil.sensors import SimulatedSensors
from hil.signals import (curvature_to_adc, dac_to_torque, decode_sensors, encoder_count,
                         encoder_sectors, load_signal_config, rad_to_sectors, torque_to_dac)
from model_builder.engines import compute_modes
from model_builder.errors import ArgumentError, PlantStateError, SpecError
from model_builder.friction import friction_torque_nm
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec, spec_from_dict
from validation.spectra import peak_frequency

SPEC = load_spec()
SIGNALS = load_signal_config(DEFAULT_SPEC_PATH)
PROFILE = load_rig_profile()
# Noise and friction off: what is left is the plant and the signal chain.
QUIET = replace(PROFILE, gauge_noise_per_m=(0.0, 0.0), coulomb_friction_nm=0.0,
                viscous_friction_nm_s_per_rad=0.0)
T = PROFILE.tick_s
# Table 2 of [Trevisani 2003], measured (alpha = 0, crank free).
TABLE2_MEASURED_HZ = {"crank": 75.92, "follower": 35.88}


def _quiet_rig(profile=QUIET, **kwargs):
    rig = EmulatedRig(SPEC, profile, SIGNALS, **kwargs)
    return rig, rig.reset(0.0)


def _holding_code(rig):
    return torque_to_dac(rig.plant.holding_torque_nm, SIGNALS)


def _damped_cosine(t, offset, amplitude, decay, f_hz, phase):
    return offset + amplitude * np.exp(-decay * t) * np.cos(2 * np.pi * f_hz * t + phase)


# --- profile and modes ---------------------------------------------------------------------------

def test_default_profile_plays_table2_measured_modes():
    """The profile's EJ factors are written to 6 digits (EJ within 5e-6, f within 2.5e-6) and
    fitted to 1e-6: 1e-4 leaves room for the finite differences of the linearisation and is a
    hundredth of the ~1 % to which a mode at one pose represents Table 2's values."""
    played = rig_frequencies(SPEC, PROFILE)
    for link, f_hz in TABLE2_MEASURED_HZ.items():
        assert played[link] == pytest.approx(f_hz, rel=1e-4)


def test_default_rig_response_shows_table2_frequencies():
    """The spectrum of the rig's own response after a torque kick: the integrator's period
    error is in the profile, so its peaks sit on Table 2.  0.15 %: a peak interpolated on a
    0.8 s record sampled at 2 ms is good to ~0.05 % (0.03 % seen against the linearised
    modes with a 16x finer step)."""
    rig, _ = _quiet_rig()
    hold = _holding_code(rig)
    curvatures = []
    for k in range(400):
        sample = rig.tick(hold + (100 if k < 2 else 0), k, enable=(k == 0))
        curvatures.append(sample.truth.curvatures_per_m)
    c = np.array(curvatures)
    t = T * np.arange(1, 401)
    keep = t > 0.01
    crank = peak_frequency(t[keep], c[keep, 0], (70.0, 82.0))
    follower = peak_frequency(t[keep], c[keep, 2], (30.0, 42.0))
    assert crank == pytest.approx(TABLE2_MEASURED_HZ["crank"], rel=1.5e-3)
    assert follower == pytest.approx(TABLE2_MEASURED_HZ["follower"], rel=1.5e-3)


def test_integrator_ratio_is_the_trapezoidal_rule_at_rho_one():
    """rho_inf = 1 is the trapezoidal rule, whose numerical frequency is exactly
    2 atan(w h / 2) / h; at rho_inf = 0.9 the leading term 1 - (w h)^2 / 12 still holds."""
    for f_hz, h in ((75.92, 5e-4), (35.88, 1e-3), (200.0, 2.5e-4)):
        wh = 2 * math.pi * f_hz * h
        assert integrator_frequency_ratio(f_hz, h, 1.0) == pytest.approx(
            2 * math.atan(wh / 2) / wh, rel=1e-12)
        assert integrator_frequency_ratio(f_hz, h, 0.9) == pytest.approx(
            1 - wh ** 2 / 12, abs=wh ** 2 / 12 * 0.05)


def test_stiffness_fit_hits_its_targets():
    crank, follower = fit_stiffness_scales(SPEC, (1, 2, 2), 5e-4, 0.9, 75.0, 36.5)
    played = played_frequencies(
        compute_modes("exudyn", with_ej_scaled(SPEC, (crank, 1.0, follower)), 0.0, "free",
                      (1, 2, 2)), 5e-4, 0.9)
    assert played["crank"] == pytest.approx(75.0, rel=1e-6)
    assert played["follower"] == pytest.approx(36.5, rel=1e-6)


def test_profile_errors_name_the_field(tmp_path):
    text = DEFAULT_PROFILE_PATH.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("torque_gain = 1.0", "torque_gain = 1.0\ntorque_gian = 1.0"))
    with pytest.raises(SpecError, match="drive.torque_gian.*unknown field"):
        load_rig_profile(bad)
    bad.write_text(text.replace("max_step_s = 5e-4", "max_step_s = 5e-3"))
    with pytest.raises(SpecError, match="plant.max_step_s.*at most one tick"):
        load_rig_profile(bad)
    with pytest.raises(SpecError, match="linkage.*'trevisani2003'"):
        rig_spec(replace(SPEC, name="other"), PROFILE)
    with pytest.raises(SpecError, match="masses.mass_c_delta_kg"):
        rig_spec(SPEC, replace(PROFILE, mass_c_delta_kg=-1.0))


# --- a rig of its own: the profile's base spec ------------------------------------------------

def _profile_file(tmp_path, text, name="rig.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_profile_names_its_base_spec_by_name_or_path(tmp_path):
    """``base_spec`` is a built-in name or a path relative to the profile; the rig's spec is
    that spec with the profile's differences, whatever spec a host runs."""
    text = DEFAULT_PROFILE_PATH.read_text()
    assert PROFILE.base_spec == DEFAULT_SPEC_PATH and PROFILE.linkage == "trevisani2003"
    stiff = DEFAULT_SPEC_PATH.read_text().replace('name = "trevisani2003"', 'name = "bench"')
    (tmp_path / "specs").mkdir()
    _profile_file(tmp_path / "specs", stiff, "bench.toml")
    local = load_rig_profile(_profile_file(tmp_path, text.replace(
        'base_spec = "trevisani2003"', 'base_spec = "specs/bench.toml"')))
    assert local.base_spec == tmp_path / "specs" / "bench.toml" and local.linkage == "bench"
    for bad, problem in (('base_spec = "nowhere"', "base_spec.*built-in spec name"),
                         ('base_spec = "specs/missing.toml"', "base_spec.*no file"),
                         ('base_spec = "trevisani2003"\nlinkage = "other"',
                          "linkage.*expected the base spec's name 'trevisani2003'")):
        with pytest.raises(SpecError, match=problem):
            load_rig_profile(_profile_file(tmp_path, text.replace(
                'base_spec = "trevisani2003"', bad)))


def test_an_old_profile_is_a_difference_from_the_built_in_spec(tmp_path):
    """A profile written before ``base_spec`` (``linkage = NAME`` only) keeps working: its base
    is the built-in spec, whose name it must carry."""
    old = DEFAULT_PROFILE_PATH.read_text().replace('base_spec = "trevisani2003"',
                                                   'linkage = "trevisani2003"')
    profile = load_rig_profile(_profile_file(tmp_path, old))
    assert profile.base_spec == DEFAULT_SPEC_PATH
    assert rig_spec_text(profile) == rig_spec_text(PROFILE)
    with pytest.raises(SpecError, match="linkage.*the built-in spec"):
        load_rig_profile(_profile_file(tmp_path, old.replace('"trevisani2003"', '"mine"')))
    with pytest.raises(SpecError, match="linkage"):
        load_rig_profile(_profile_file(tmp_path, old.replace('linkage = "trevisani2003"', "")))


def test_the_rig_spec_text_is_the_base_text_with_the_profiles_changes():
    """The text the rig's SHA-256 is taken of reads back as the spec its plant is built from,
    to the last bit; only the changed numbers' lines differ from the base file (each with its
    old value); a profile that changes nothing plays the base text itself."""
    text = rig_spec_text(PROFILE)
    rig = rig_spec(SPEC, PROFILE)
    assert replace(spec_from_dict(tomllib.loads(text)), source="") == replace(rig, source="")
    assert rig.motor_friction == motor_friction(PROFILE)
    base = DEFAULT_SPEC_PATH.read_text().splitlines()
    changed = [b for a, b in zip(base, text.splitlines()) if a != b]
    assert len(text.splitlines()) == len(base) and len(changed) == 4    # 2 EJ, Tc, b
    assert all(line.endswith("(rig profile default)") for line in changed)
    same = replace(PROFILE, ej_scales=(1.0, 1.0, 1.0), coulomb_friction_nm=0.0,
                   viscous_friction_nm_s_per_rad=0.0)
    assert rig_spec_text(same) == DEFAULT_SPEC_PATH.read_text()


def test_steep_friction_is_sampled_in_parts_not_refused():
    """A held friction sample removes (Tc / w_s + b) dt / J_A of the hub's speed; the drive
    samples the law at the start of the fewest equal parts of a tick that keep this at or
    below 0.5, as the twin's plant does (model_builder.friction.sampling_divisions).  The
    default profile: 0.41, one part; Coulomb 0.03 N m and viscous 3e-4 at w_s = 0.2 rad/s
    (0.61, once refused): two; w_s = 0.01 rad/s (8.2): seventeen."""
    for coulomb, viscous, smoothing, parts in ((0.02, 2e-4, 0.2, 1), (0.03, 3e-4, 0.2, 2),
                                               (0.02, 2e-4, 0.01, 17)):
        profile = replace(PROFILE, coulomb_friction_nm=coulomb,
                          viscous_friction_nm_s_per_rad=viscous,
                          friction_smoothing_rad_per_s=smoothing)
        rig = EmulatedRig(SPEC, profile, SIGNALS)
        fraction = (coulomb / smoothing + viscous) * T / SPEC.inertia_a_kgm2
        assert rig.friction_parts == parts
        assert fraction / parts <= 0.5 < fraction / max(parts - 1, 1e-9)


# --- the drive -----------------------------------------------------------------------------------

def test_parked_rig_is_held_by_its_brake():
    """Before the first enable the drive gives no torque and the brake holds the equilibrium."""
    rig, first = _quiet_rig()
    for _ in range(50):
        sample = rig.tick()
        assert not (sample.drive_enabled or sample.watchdog_tripped or sample.command_applied)
        assert sample.motor_torque_nm == 0.0 and sample.dac_code == 0
    assert sample.truth.alpha_rad == pytest.approx(first.truth.alpha_rad, abs=1e-12)
    assert sample.frame == first.frame


def test_watchdog_trips_after_20_ms_of_silence_and_needs_an_explicit_clear():
    rig, _ = _quiet_rig()
    hold = _holding_code(rig)
    for k in range(10):
        sample = rig.tick(hold, k, enable=True)
        assert sample.drive_enabled and sample.command_applied and sample.command_seq == k
        assert sample.motor_torque_nm == dac_to_torque(hold, SIGNALS)
    silent = [rig.tick() for _ in range(15)]
    first = next(j for j, s in enumerate(silent) if s.watchdog_tripped)
    # Tick `first` starts (first + 1) T after the start of the last commanded tick.
    assert 0.020 - 1e-12 <= (first + 1) * T <= 0.022 + 1e-12
    for s in silent[:first]:           # the drive holds the last command meanwhile
        assert s.drive_enabled and s.dac_code == hold and s.command_seq == 9
    for s in silent[first:]:
        assert s.watchdog_tripped and not s.drive_enabled and not s.command_applied
        assert s.motor_torque_nm == 0.0 and s.dac_code == 0 and s.command_seq is None
    held = silent[first].truth.alpha_rad
    # Commands with ENABLE alone do not resume: the trip must be cleared explicitly.
    for k in range(5):
        sample = rig.tick(hold, 100 + k, enable=True)
        assert sample.watchdog_tripped and sample.motor_torque_nm == 0.0
    assert sample.truth.alpha_rad == pytest.approx(held, abs=1e-9)      # the brake holds
    sample = rig.tick(hold, 200, clear_trip=True)
    assert not sample.watchdog_tripped and not sample.drive_enabled
    sample = rig.tick(hold, 201, enable=True)
    assert sample.drive_enabled and sample.command_seq == 201
    assert sample.motor_torque_nm == dac_to_torque(hold, SIGNALS)
    sample = rig.tick(hold, 202, stop=True)
    assert not sample.drive_enabled and sample.motor_torque_nm == 0.0


def test_the_brake_is_passive_however_often_it_is_switched():
    """The drive left without torque (code 0), the crank falls under gravity while the host's
    stops and enables engage and release the brake at random ticks, often at speed.  A brake
    only takes energy out, so the rig runs on and the hub's kinetic energy never exceeds the
    most the linkage can give: every moving mass falling through the mechanism's whole height
    (at most twice its links' lengths).  (Before the plant's integration restarted at each
    switch, generalized-alpha's accelerations of the old constraint set pumped energy in: the
    hub reached 2,072 rad/s, the bound is 263, then Exudyn's Newton iteration failed.)"""
    links = (SPEC.crank, SPEC.coupler, SPEC.follower)
    moving_kg = sum(link.mass_kg for link in links) + SPEC.mass_b_kg + SPEC.mass_c_kg
    height_m = 2.0 * sum(link.length_m for link in links)
    energy_j = moving_kg * SPEC.gravity_m_per_s2 * height_m
    rng = np.random.default_rng(1)
    requests = rng.random(1000)
    rig, _ = _quiet_rig()
    rates = []
    for k, r in enumerate(requests):
        if r < 0.05:
            sample = rig.tick(0, k, stop=True)
        elif r < 0.10:
            sample = rig.tick(0, k, enable=True, clear_trip=True)
        else:
            sample = rig.tick(0, k, enable=(k == 0))
        rates.append(sample.crank_rate_rad_per_s)
    assert rig.status == "running"
    assert np.count_nonzero(requests < 0.05) > 30                  # the brake was switched
    assert max(np.abs(rates)) > 5.0                                # at speed
    assert 0.5 * SPEC.inertia_a_kgm2 * max(np.abs(rates)) ** 2 <= energy_j


def test_friction_dissipates():
    """A torque pulse spins the crank up, then only the holding torque is commanded: with
    friction the crank turns less and more slowly (compared over windows of 25 ticks: its
    angle and rate carry the ~76 Hz vibration of the crank mode, which friction also damps),
    and friction's work is negative."""
    friction = replace(QUIET, coulomb_friction_nm=0.1, viscous_friction_nm_s_per_rad=2e-3,
                       friction_smoothing_rad_per_s=1.0)
    runs = []
    for profile in (QUIET, friction):
        rig, _ = _quiet_rig(profile)
        hold = _holding_code(rig)
        runs.append([rig.tick(hold + (300 if k < 25 else 0), k, enable=(k == 0))
                     for k in range(75)])
    free, braked = ([s.truth.alpha_rad for s in run] for run in runs)
    assert free[-1] > math.radians(10.0)
    windows = [slice(0, 25), slice(25, 50), slice(50, 75)]
    mean_free = [np.mean(free[w]) for w in windows]
    mean_braked = [np.mean(braked[w]) for w in windows]
    assert all(b < f for b, f in zip(mean_braked, mean_free))
    assert mean_braked[2] - mean_braked[1] < mean_free[2] - mean_free[1]
    rates = np.array([s.crank_rate_rad_per_s for s in runs[1]])
    torques = np.array([s.friction_torque_nm for s in runs[1]])
    mean_rates = 0.5 * (rates + np.concatenate([[0.0], rates[:-1]]))
    assert np.sum(torques * mean_rates) * T < 0.0
    # Each tick's friction is the profile's law at the rate the tick started with.
    for k in range(1, 75):
        assert torques[k] == friction_torque_nm(rates[k - 1], motor_friction(friction))


def test_commands_are_checked():
    rig = EmulatedRig(SPEC, QUIET, SIGNALS)
    with pytest.raises(PlantStateError, match="reset"):
        rig.tick()
    rig.reset(0.0)
    with pytest.raises(ArgumentError, match="dac_code.*-2048, 2047"):
        rig.tick(2048, 0, enable=True)
    with pytest.raises(ArgumentError, match="dac_code.*with the drive requests"):
        rig.tick(None, None, enable=True)


# --- determinism and the signal chain ------------------------------------------------------------

def test_same_seed_same_samples():
    def frames(seed):
        rig = EmulatedRig(SPEC, PROFILE, SIGNALS, seed=seed)
        out = []
        for _ in range(2):                       # a reset restarts the noise from the seed
            rig.reset(0.0)
            hold = _holding_code(rig)
            out.append([rig.tick(hold, k, enable=(k == 0)) for k in range(40)])
        return out

    a, b, c = frames(1), frames(1), frames(2)
    assert [s.frame for s in a[0]] == [s.frame for s in b[0]] == [s.frame for s in a[1]]
    assert [s.truth.c3_per_m for s in a[0]] == [s.truth.c3_per_m for s in b[0]]
    assert [s.frame for s in a[0]] != [s.frame for s in c[0]]


def test_frames_are_the_signal_chain_of_the_plant():
    """Noise off, with a gauge bias: each frame is SimulatedSensors (drive low-pass, encoder,
    ADC of hil.signals) applied to the plant's curvature plus the bias."""
    bias = (0.01, -0.005)
    rig, first = _quiet_rig(replace(QUIET, gauge_bias_per_m=bias))
    hold = _holding_code(rig)
    samples = [rig.tick(hold + (200 if k < 10 else 0), k, enable=(k == 0)) for k in range(60)]
    sensors = SimulatedSensors(SIGNALS, T)
    biased = [replace(s.truth, c1_per_m=s.truth.c1_per_m + bias[0],
                      c3_per_m=s.truth.c3_per_m + bias[1]) for s in (first, *samples)]
    assert sensors.reset(biased[0]) == first.frame
    for m, sample in zip(biased[1:], samples):
        assert sensors.read(m) == sample.frame
        assert sample.frame.adc_c1 == curvature_to_adc(m.c1_per_m, 1, SIGNALS)
        assert sample.frame.adc_c3 == curvature_to_adc(m.c3_per_m, 3, SIGNALS)
        assert sample.dac_code == hold + (200 if sample.k <= 10 else 0)
        assert sample.motor_torque_nm == dac_to_torque(sample.dac_code, SIGNALS)
    assert samples[-1].truth.alpha_rad > first.truth.alpha_rad + 1e-3     # it did move


# --- faults --------------------------------------------------------------------------------------

def test_follower_stiffness_fault_acts_like_a_softer_follower():
    """Brake on (the crank held, the linkage statically determinate): -10 % EJ at 0.1 s scales
    the follower's static curvature by 1/0.9 and its mode (99 % of its strain energy in the
    follower) by ~sqrt(0.9).  Fitted on the free vibration the step in EJ starts."""
    rig, first = _quiet_rig(faults=parse_faults("follower-stiffness=-10%@0.1"))
    c3 = np.array([rig.tick().truth.c3_per_m for _ in range(350)])
    t = T * np.arange(1, 351)
    before, after = t <= 0.1 + 1e-9, t > 0.1 + 1e-9
    assert c3[before] == pytest.approx(first.truth.c3_per_m, abs=1e-12)
    locked = compute_modes("exudyn", rig.rig_spec, 0.0, "locked", QUIET.mesh).link_frequencies()
    f0 = locked["follower"] * integrator_frequency_ratio(locked["follower"], QUIET.max_step_s,
                                                         QUIET.rho_inf)
    guess = [c3[after].mean(), c3[after][0] - c3[after].mean(), 1.0, 0.95 * f0, 0.0]
    fit, _ = curve_fit(_damped_cosine, t[after] - 0.1, c3[after], p0=guess)
    assert fit[0] / first.truth.c3_per_m == pytest.approx(1 / 0.9, rel=1e-3)
    assert fit[3] / f0 == pytest.approx(math.sqrt(0.9), rel=2e-3)


def test_tip_mass_fault_changes_weight_and_inertia():
    """+0.05 kg at C, brake on: the lowest locked-crank mode moves to the linearised value of
    the heavier linkage (which the solver only shows if its mass matrix was recomputed)."""
    rig, _ = _quiet_rig(faults=parse_faults("tip-mass=+0.05kg@0.02"))
    c1 = np.array([rig.tick().truth.c1_per_m for _ in range(510)])
    t = T * np.arange(1, 511)
    measured = peak_frequency(t[t > 0.02], c1[t > 0.02], (6.0, 14.0))
    heavy = replace(rig.rig_spec, mass_c_kg=rig.rig_spec.mass_c_kg + 0.05)
    expected = compute_modes("exudyn", heavy, 0.0, "locked", QUIET.mesh).frequencies_hz[0]
    nominal = compute_modes("exudyn", rig.rig_spec, 0.0, "locked", QUIET.mesh).frequencies_hz[0]
    assert nominal - expected > 0.04 * nominal
    assert measured == pytest.approx(expected, rel=5e-3)


def test_torque_gain_gauge_bias_and_encoder_glitch_faults():
    faults = parse_faults("torque-gain=-15%@0.02,gauge-bias=C3:+0.02@0.04,"
                          "encoder-glitch=100@0.06")
    rig, first = _quiet_rig(faults=faults)
    hold = _holding_code(rig)
    samples = [rig.tick(hold, k, enable=(k == 0)) for k in range(60)]
    for s in samples:
        started = (s.k - 1) * T + 1e-9              # the tick's start time
        gain = 0.85 if started >= 0.02 else 1.0
        bias = 0.02 if started >= 0.04 else 0.0
        assert s.motor_torque_nm == pytest.approx(dac_to_torque(hold, SIGNALS) * gain,
                                                  rel=1e-12)
        assert s.frame.adc_c3 == curvature_to_adc(s.truth.c3_per_m + bias, 3, SIGNALS)
        assert s.fault_injected == (started >= 0.02)
    sectors = encoder_sectors(rig.sensors.drive_alpha_rad, SIGNALS)
    assert samples[-1].frame.encoder_count == encoder_count(sectors + 100, SIGNALS)
    assert not first.fault_injected
    rig.reset(0.0)                                   # a reset re-arms every fault
    assert rig.tick(hold, 0, enable=True).motor_torque_nm == dac_to_torque(hold, SIGNALS)


def test_tip_mass_faults_keep_the_mass_non_negative():
    with pytest.raises(FaultError, match="'tip-mass=-0.2kg@1': expected the mass at C"):
        EmulatedRig(SPEC, QUIET, SIGNALS, faults=parse_faults("tip-mass=-0.2kg@1"))


# --- observe mode --------------------------------------------------------------------------------

def test_observe_mode_runs_the_paper_controller_on_its_own_frames():
    config = load_controller_config(DEFAULT_SPEC_PATH)

    def step(t_s):
        return math.radians(45.0) if t_s >= 0.1 - 1e-9 else 0.0

    onboard = OnboardController(SPEC, config, SIGNALS, step)
    rig, first = _quiet_rig(onboard=onboard)
    samples = [rig.tick(0, 0, enable=True)] + [rig.tick() for _ in range(299)]
    assert all(s.observe_mode and s.drive_enabled and not s.command_applied for s in samples)
    # Replayed on the host's side, the same frames give the same reference and DAC codes.
    host = PaperController(config, SPEC)
    sensed = decode_sensors(first.frame, 0, SIGNALS)
    host.reset(0.0, sensed.sectors, sensed.c1_per_m, sensed.c3_per_m)
    frames = [first.frame] + [s.frame for s in samples[:-1]]
    for k, (frame, sample) in enumerate(zip(frames, samples)):
        sensed = decode_sensors(frame, sensed.sectors, SIGNALS)
        reference = rad_to_sectors(step(k * T), SIGNALS)
        terms = host.step(reference, sensed.sectors, sensed.alpha_rad, sensed.c1_per_m,
                          sensed.c3_per_m)
        assert sample.reference_sectors == reference
        assert sample.dac_code == torque_to_dac(terms.total_nm, SIGNALS)
    assert samples[-1].reference_sectors == 2048
    assert math.degrees(samples[-1].truth.alpha_rad) > 40.0
