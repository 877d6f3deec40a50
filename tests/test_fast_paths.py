"""The fast paths compute what the reference formulas compute.

* the element-by-element ERLS residual is eq. (23) written densely here from the assembled
  matrices of eqs. (16)-(19), and its iteration matrix the residual's derivative;
* the compiled simulation loop gives the same ticks as the Python :class:`ControlLoop`;
* the compiled laws of the controller and of the signal chain are sections 4.3 and 5 of the
  paper written out here, independently of the code under test;
* the plant's fast observer API is the checked door without the Measurement;
* the lockstep twin's compiled predict-correct is the Kalman correction written with that API.
"""

import collections
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.signal

from controller.scheme import PaperController
from hil.signals import (O_ADC1, O_ADC3, O_ALPHA, O_C1, O_C3, O_COUNT, O_DRIVE, O_SECTORS,
                         actuate_k, adc_to_curvature, chain_parameters, curvature_to_adc,
                         decode_sensors, encode_sensors, lowpass_coefficients, lowpass_step,
                         rad_to_sectors, sense_k)
from model_builder.erls import ErlsPlant, build_erls, pack_state, split_state, static_equilibrium
from model_builder.erls.kernels import assemble
from model_builder.erls.residual import N_RESIDUAL_VECTORS, W_R, evaluate
from model_builder.errors import PlantStateError
from model_builder.rigid import gravity_torque_nm
from twin.loop import compiled as compiled_loop
from twin.loop.configuration import load_configuration
from twin.loop.experiments import StepExperiment, run_step
from twin.lockstep.observer import LockstepTwin

CFG = load_configuration()
SPEC = CFG.linkage


def _moving_state(model, seed):
    """A state off equilibrium: static deflection plus random elastic motion, q rotating."""
    rng = np.random.default_rng(seed)
    st = static_equilibrium(model, math.radians(10.0))
    n = model.n_dof
    x = pack_state(model, st.q_rad, st.u) + np.append(1e-4 * rng.standard_normal(n - 1), 0.0)
    v = np.append(1e-2 * rng.standard_normal(n - 1), 2.0)
    xdd = np.append(rng.standard_normal(n - 1), -5.0)
    return x, v, xdd


def _residual(model, x, v, xdd, torque, n_mat=0, gp=0.0, bp=0.0):
    """The compiled residual (and with ``n_mat`` = 1 the iteration matrix) at a state."""
    n = model.n_dof
    w, J = np.zeros((N_RESIDUAL_VECTORS, n)), np.zeros((1, n, n))
    evaluate(model.arrays, w, J, x, v, xdd, torque, n_mat, (1.0, 0.0, 0.0), (gp, 0.0, 0.0),
             (bp, 0.0, 0.0))
    return w[W_R].copy(), J[0]


@pytest.mark.parametrize("mesh", [(1, 2, 2), (2, 3, 3), (3, 1, 4)])
def test_element_residual_is_eq23_of_the_assembled_matrices(mesh):
    """Eq. (23) written densely from M, K, M_G, f_g, S, dS/dq of eqs. (3)-(19): the product's
    element-by-element residual leaves out no term (gravity on the elastic rows, Coriolis,
    centripetal, either Rayleigh term, the torque), to round-off of the largest force."""
    model = build_erls(SPEC, mesh)
    a = model.arrays
    x, v, xdd = _moving_state(model, 1)
    q, u = split_state(model, x)
    qd, ud = split_state(model, v)
    M, K, MG1, fg, S, dS = assemble(a, q)
    f = fg - (M @ dS) * qd**2 - 2.0 * qd * MG1 @ ud - a.beta * M @ ud
    f[a.dof_a] += 0.7
    idx = model.independent
    F = np.append((f - a.gamma * K @ ud - K @ u)[idx], S @ f)
    Mhat = np.block([[M[np.ix_(idx, idx)], (M @ S)[idx, None]],
                     [(S @ M)[None, idx], np.array([[S @ M @ S]])]])
    r = _residual(model, x, v, xdd, 0.7)[0]
    assert np.max(np.abs(r - (F - Mhat @ xdd))) < 1e-11 * np.max(np.abs(F))


@pytest.mark.parametrize("mesh", [(1, 2, 2), (2, 3, 3)])
def test_iteration_matrix_is_the_derivative_of_the_residual(mesh):
    """J = Mhat + gp dR/dx' + bp dR/dx (q-dependence of the matrices left out): compared with
    central differences of the residual in which x and x' move with the accelerations."""
    model = build_erls(SPEC, mesh)
    x, v, xdd = _moving_state(model, 2)
    n = model.n_dof
    gp, bp = 1e-4, 2e-8
    J = _residual(model, x, v, xdd, 0.3, 1, gp, bp)[1]

    def residual(da):
        # x, x' move with the accelerations; the matrices' own q-dependence is frozen.
        xx, vv = x + bp * da, v + gp * da
        xx[-1] = x[-1]
        return _residual(model, xx, vv, xdd + da, 0.3)[0]

    eps = 1e-3
    fd = np.column_stack([(residual(eps * e) - residual(-eps * e)) / (2 * eps)
                          for e in np.eye(n)])
    # The residual is linear in the elastic accelerations at a fixed q and qdot, so the central
    # differences are exact but for round-off (measured 1.6e-10 and 1.0e-9 of max |J| on the two
    # meshes); the smallest term asked for, the Coriolis part gp 2 qdot M_G, is 8e-7 of it.
    assert np.max(np.abs(-fd[:, :-1] - J[:, :-1])) < 1e-7 * np.max(np.abs(J))


@pytest.mark.parametrize("vibration_control", [True, False])
def test_compiled_loop_gives_the_python_loops_ticks(vibration_control):
    short = StepExperiment(duration_s=0.4)
    runs = [run_step(CFG, plant=ErlsPlant(SPEC, (1, 2, 2)), experiment=short,
                     vibration_control=vibration_control, compiled=c) for c in (True, False)]
    fast, slow = (r.columns() for r in runs)
    assert runs[0].status == runs[1].status == "completed"
    assert list(fast) == list(slow) == list(compiled_loop.COLUMNS)
    for key in fast:
        assert np.array_equal(fast[key], slow[key]), key


def test_compiled_run_continues_where_the_python_loop_stands():
    """Plant counters, time and the loop's tick count come out as after Python ticks."""
    plants = [ErlsPlant(SPEC, (1, 2, 2)) for _ in range(2)]
    runs = [run_step(CFG, plant=pl, experiment=StepExperiment(duration_s=0.1), compiled=c)
            for pl, c in zip(plants, (True, False))]
    assert plants[0].t_s == plants[1].t_s
    assert plants[0].n_steps == plants[1].n_steps
    assert plants[0].n_iterations == plants[1].n_iterations
    assert len(runs[0].records) == len(runs[1].records) == 51


class WrittenOut:
    """Section 4.3 of [Trevisani 2003] written out sample by sample from the paper, with no
    code of ``controller``: D(s) = s / (1 + s Tc) (eq. 24) by Tustin's rule or the backward
    difference, limited to +-S1 (eq. 26) on its output or also in its memory; M_p = Kp e
    (eq. 27), M_d = Kd Dlim (eq. 25); the integral of eqs. (28)-(31), each e limited to +-S2,
    the sum to +-S3, M_i = Ki T sum (eq. 29) or Ki sum; the rigid kinetostatic gravity torque
    (section 4.3.1, model_builder.rigid); M_ci = sign_i Kci Cbar_i (eq. 32) with Cbar = C -
    the mean of the n samples before it; the total clipped at the motor's limit."""

    def __init__(self, c, spec):
        self.c, self.spec = c, spec
        T, tc = c.sampling_time_s, c.tc_s
        if c.derivative_discretisation == "tustin":
            self.b, self.a = 2.0 / (T + 2.0 * tc), (2.0 * tc - T) / (T + 2.0 * tc)
        else:
            self.b, self.a = 1.0 / (T + tc), tc / (T + tc)
        self.ki = c.ki_nm_per_sector_s * (T if c.integral_reading == "eq29" else 1.0)

    def reset(self, reference, measured, c1, c3):
        n = self.c.n_detrend_samples
        self.e_prev, self.y, self.sum = reference - measured, 0.0, 0.0
        self.past = [collections.deque([c] * n, maxlen=n) for c in (c1, c3)]

    def step(self, reference, measured, alpha_rad, c1, c3) -> dict:
        c = self.c
        e = reference - measured
        y = self.b * (e - self.e_prev) + self.a * self.y
        y_lim = min(max(y, -c.s1_sectors_per_s), c.s1_sectors_per_s)
        self.e_prev, self.y = e, (y_lim if c.derivative_limit == "state" else y)
        self.sum = min(max(self.sum + min(max(e, -c.s2_sectors), c.s2_sectors),
                           -c.s3_sectors), c.s3_sectors)
        cbar = []
        for past, value in zip(self.past, (c1, c3)):
            cbar.append(value - sum(past) / len(past))
            past.append(value)
        torques = [c.kp_nm_per_sector * e, c.kd_nm_s_per_sector * y_lim, self.ki * self.sum,
                   gravity_torque_nm(self.spec, alpha_rad),
                   c.vibration_sign_c1 * c.kc1_nm2 * cbar[0],
                   c.vibration_sign_c3 * c.kc3_nm2 * cbar[1]]
        total = sum(torques)
        limit = c.torque_limit_nm
        return dict(zip(("error_sectors", "rate_sectors_per_s", "rate_limited_sectors_per_s",
                         "integral_sum_sectors", "c1_detrended_per_m", "c3_detrended_per_m",
                         "proportional_nm", "derivative_nm", "integral_nm", "gravity_nm",
                         "vibration_c1_nm", "vibration_c3_nm", "total_unlimited_nm",
                         "total_nm"),
                        (e, y, y_lim, self.sum, *cbar, *torques, total,
                         min(max(total, -limit), limit))))


@pytest.mark.parametrize("variant", [
    {},
    {"derivative_discretisation": "backward_euler", "derivative_limit": "state",
     "integral_reading": "per_sample", "vibration_sign_c1": 1, "vibration_sign_c3": -1},
    {"kc1_nm2": 0.0, "kc3_nm2": 0.0, "n_detrend_samples": 3}])
def test_controller_law_is_section_4_3_written_out(variant):
    """The compiled law (controller.laws.controller_step through PaperController.step, the
    loop's path) against the paper's equations written out above, on a run that drives every
    limit: a 45 deg reference step (the rate saturates at S1), errors beyond S2, a sum that
    reaches S3, curvature spikes that push the total past the motor's 11 N m."""
    config = replace(CFG.controller, **variant)
    ctrl, paper = PaperController(config, SPEC), WrittenOut(config, SPEC)
    ctrl.reset(0.0, 3.0, 1e-3, -2e-3)
    paper.reset(0.0, 3.0, 1e-3, -2e-3)
    rng = np.random.default_rng(3)
    limits = collections.Counter()
    for k in range(120):
        reference = 2048.0 if k >= 10 else 0.0
        measured = 2048.0 * (1.0 - math.exp(-k / 30.0)) * (k >= 10) + rng.integers(-3, 4)
        c1, c3 = (0.8, -0.1) if k in (40, 41) else 1e-3 * rng.standard_normal(2)
        alpha = measured * 2 * math.pi / 16384
        terms = ctrl.step(reference, measured, alpha, c1, c3)
        expected = paper.step(reference, measured, alpha, c1, c3)
        for name, value in expected.items():
            assert getattr(terms, name) == pytest.approx(value, rel=1e-12, abs=1e-15), (k, name)
        limits.update({"S1": abs(expected["rate_sectors_per_s"]) > config.s1_sectors_per_s,
                       "S3": abs(expected["integral_sum_sectors"]) == config.s3_sectors,
                       "torque": terms.saturated})
    assert limits["S1"] and limits["S3"] and (limits["torque"] or not config.kc1_nm2)


def test_signal_chain_kernel_is_section_5_written_out():
    """The compiled chain (hil.signals.sense_k, actuate_k: the simulation's and the twin's path)
    against section 5 written out: the drive's low-pass 1 / (1 + s/w) sampled ramp-invariant at
    T (scipy.signal.cont2discrete, first-order hold), the angle in whole sectors (round half to
    even) on a 24-bit counter that wraps (it does, here, out and back: the counter starts 40
    sectors below 2^24), 12-bit bipolar ADC codes of C / full scale clipped at the rails (C1 spikes past
    them), decoded back, and the DAC's codes of torque / 11 N m."""
    cfg = replace(CFG.signals, counter_at_start=2**24 - 40)
    T = CFG.sampling_time_s
    span, half = 2**24, 2**11
    numd, dend, _ = scipy.signal.cont2discrete(([1.0], [1.0 / cfg.lowpass_rad_per_s, 1.0]),
                                               T, method="foh")
    b0, b1, a1 = numd[0][0], numd[0][1], dend[1]
    cp = chain_parameters(cfg, T)
    ds = np.array([0.0, 0.0, 0.0])
    out = np.zeros(8)
    rng = np.random.default_rng(4)
    y = x_prev = 0.0
    wrapped = clipped = False
    sectors_seen = []
    out_and_back = 0.06 * np.sin(np.linspace(0.0, math.pi, 60))
    for alpha in out_and_back + 1e-3 * rng.standard_normal(60):
        c1, c3 = 0.02 * rng.standard_normal(2)
        c1 = 0.7 if rng.random() < 0.1 else c1
        sense_k(cp, ds, alpha, c1, c3, out)
        y = -a1 * y + b0 * alpha + b1 * x_prev
        x_prev = alpha
        sectors = round(y * 16384 / (2 * math.pi))
        codes = [max(-half, min(half - 1, round(v / fs * half)))
                 for v, fs in ((c1, cfg.c1_full_scale_per_m), (c3, cfg.c3_full_scale_per_m))]
        assert out[O_DRIVE] == pytest.approx(y, rel=1e-12, abs=1e-15)
        assert (out[O_COUNT], out[O_ADC1], out[O_ADC3]) == ((sectors + span - 40) % span, *codes)
        assert out[O_SECTORS] == sectors                    # unwrapped across the wrap
        assert out[O_ALPHA] == pytest.approx(sectors * 2 * math.pi / 16384, rel=1e-15)
        assert (out[O_C1], out[O_C3]) == pytest.approx(
            (codes[0] * cfg.c1_full_scale_per_m / half,
             codes[1] * cfg.c3_full_scale_per_m / half), rel=1e-15)
        wrapped |= out[O_COUNT] < 1000
        clipped |= codes[0] == half - 1
        sectors_seen.append(sectors)
    # the crank goes out and back: the counter wraps both ways
    assert wrapped and clipped and sectors_seen[-1] < 40 < max(sectors_seen)
    for torque in (1.2345, -3.0, 11.0, 12.5, -20.0):
        code = max(-half, min(half - 1, round(torque / 11.0 * half)))
        assert actuate_k(cp, torque) == (code, pytest.approx(code * 11.0 / half, rel=1e-15))


def test_advance_signals_is_advance_without_the_measurement():
    a, b = ErlsPlant(SPEC, (1, 2, 2)), ErlsPlant(SPEC, (1, 2, 2), link_points=False)
    with pytest.raises(PlantStateError):
        b.advance_signals(1.0, 2e-3)
    a.reset(0.0)
    b.reset(0.0)
    hold = a.holding_torque_nm
    for k in range(20):
        m = a.advance(hold + 0.1 * k, 2e-3)
        s = b.advance_signals(hold + 0.1 * k, 2e-3)
        assert (m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m) == tuple(s)
    assert (a.t_s, a.n_steps) == (b.t_s, b.n_steps)
    assert len(m.link_points_m) == 3
    dx = np.full(a.model.n_dof, 1e-7)
    x, v = a.state
    a.set_state(x + dx, v - dx)
    b.add_to_state(dx, -dx)
    assert np.array_equal(a.state[0], b.state[0]) and np.array_equal(a.state[1], b.state[1])


def test_compiled_observer_step_is_the_kalman_correction():
    """LockstepTwin.step (one compiled call) against the filter written with the plant's
    public API: predict through advance_signals and the drive filter, correct by the
    schedule's gain at the measured pose, compare through the encoder and the ADCs."""
    frames = run_step(CFG, plant=ErlsPlant(SPEC, (2, 3, 3)),
                      experiment=StepExperiment(duration_s=0.3)).records
    T, cfg = CFG.sampling_time_s, CFG.signals
    twin = LockstepTwin(SPEC, cfg, T, CFG.observer)
    ref = ErlsPlant(SPEC, CFG.observer.mesh, max_step_s=CFG.observer.max_step_s,
                    link_points=False)
    lp = lowpass_coefficients(cfg.lowpass_rad_per_s, T, cfg.lowpass_discretisation)
    n, spr = ref.model.n_dof, rad_to_sectors(1.0, cfg)
    first = frames[0]
    twin.reset(first.sensed, first.torque_nm)
    ref.reset(first.sensed.alpha_rad)
    d = first.torque_nm - ref.holding_torque_nm
    alpha_f = alpha_prev = ref.alpha_rad
    for prev, rec in zip(frames, frames[1:]):
        s = rec.sensed
        tick = twin.step(s, prev.torque_nm, True)
        alpha, c1, c2, c3 = ref.advance_signals(prev.torque_nm + d, T)
        predicted = np.array([lowpass_step(lp, alpha_f, alpha_prev, alpha), c1, c3])
        nu = np.array([s.alpha_rad, s.c1_per_m, s.c3_per_m]) - predicted
        gain, cov, freqs = twin.schedule.at(s.alpha_rad)
        dz = gain @ nu
        ref.add_to_state(dz[:n], dz[n:2 * n])
        d += dz[2 * n]
        alpha_f, alpha_prev = predicted[0] + dz[2 * n + 1], ref.alpha_rad
        residual = (s.sectors - round(predicted[0] * spr),
                    *(m - adc_to_curvature(curvature_to_adc(p, ch, cfg), ch, cfg)
                      for m, p, ch in ((s.c1_per_m, c1, 1), (s.c3_per_m, c3, 3))))
        np.testing.assert_allclose(tick.predicted, predicted, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(tick.innovation, nu * [spr, 1, 1], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tick.residual, residual, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(tick.innovation_std, np.sqrt(np.diag(cov)) * [spr, 1, 1],
                                   rtol=1e-12)
        np.testing.assert_allclose(tick.link_frequencies_hz, freqs, rtol=1e-12)
        assert tick.torque_disturbance_nm == pytest.approx(d, rel=1e-9, abs=1e-12)
        assert (tick.twin_alpha_rad, tick.twin_c2_per_m) == pytest.approx((alpha, c2),
                                                                          rel=1e-12)
    assert (twin.plant.t_s, twin.plant.n_steps) == (ref.t_s, ref.n_steps)
    np.testing.assert_allclose(twin.plant.state[0], ref.state[0], rtol=1e-9, atol=1e-15)


def test_a_twin_whose_plant_fails_starts_again_from_the_rig():
    """A tick the compiled predict-correct cannot finish (Newton diverges under a torque no
    drive gives) re-initialises the twin at the frame and says why; the twin restarts with the
    frame's torque as applied (the excess over its holding torque in d), so it tracks again
    from the first frame after one whose torque it can hold."""
    cfg = CFG.signals
    twin = LockstepTwin(SPEC, cfg, CFG.sampling_time_s, CFG.observer)
    frame = decode_sensors(encode_sensors(0.0, 0.0, 0.0, cfg), 0, cfg)
    rest = twin.reset(frame, 1.2).twin_alpha_rad
    hold = twin.plant.holding_torque_nm
    tick = twin.step(frame, 1e5, True)
    assert not tick.tracking and twin.n_reinit == 1
    assert "Newton did not converge" in twin.messages[-1]
    assert twin.plant.status == "running" and tick.twin_alpha_rad == rest
    assert twin.torque_disturbance_nm == pytest.approx(1e5 - hold)
    assert not twin.step(frame, hold, True).tracking and twin.n_reinit == 2
    tick = twin.step(frame, hold, True)
    assert tick.tracking and twin.n_reinit == 2
    assert abs(tick.innovation[0]) < 1.0          # sectors: at rest where the rig is
