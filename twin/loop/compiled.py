"""The control loop of :mod:`twin.loop.discrete` compiled whole, for pure simulation and studies.

Each tick does what :meth:`twin.loop.discrete.ControlLoop.tick` does, by the same compiled step
functions the Python loop reaches through its objects: the signal chain
(:func:`hil.signals.sense_k`, :func:`hil.signals.actuate_k`), the controller
(:func:`controller.laws.controller_step`), together :func:`control_tick`, and the plant under
the motor torque plus the spec's shaft friction -- the ERLS
(:func:`model_builder.erls.plant.driven`) or the modal ERLS
(:func:`model_builder.erls_modal.kernels.modal_tick`) -- over the arrays those objects own.  A
run is set up and reset by a :class:`~twin.loop.discrete.ControlLoop` (so both paths
start from the same state), advanced here in chunks of ticks (between which ``stop()`` is
polled), and handed back to the loop; ``tests/test_fast_paths.py`` checks that both paths
give the same ticks.

Each tick writes one row of :data:`COLUMNS`, the scalar fields of
:meth:`twin.loop.discrete.TickRecord.as_row` in order.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from controller.laws import controller_step
from controller.references import sampled
from controller.scheme import TorqueTerms
from hil.sensors import SimulatedSensors
from hil.signals import (D_SECTORS, O_ADC1, O_ADC3, O_ALPHA, O_C1, O_C3, O_COUNT, O_DRIVE,
                         O_SECTORS, DecodedSensors, SensorFrame, actuate_k, sense_k)
from model_builder.erls import ErlsPlant
from model_builder.erls.plant import driven
from model_builder.erls.stepper import A_ALPHA, A_DONE, A_ITER, A_OK
from model_builder.erls_modal.kernels import M_ALPHA, M_DONE, M_OK, modal_tick
from model_builder.erls_modal.plant import ModalErlsPlant
from model_builder.jit import njit
from model_builder.plant import Measurement
from twin.loop.discrete import ControlLoop, TickRecord

COLUMNS = ("k", "t_s", "reference_rad", "alpha_rad", "c1_per_m", "c2_per_m", "c3_per_m",
           "drive_alpha_rad", "encoder_count", "adc_c1", "adc_c3", "sensed_sectors",
           "sensed_alpha_rad", "sensed_c1_per_m", "sensed_c3_per_m", "reference_sectors",
           "measured_sectors", "error_sectors", "rate_sectors_per_s",
           "rate_limited_sectors_per_s", "integral_sum_sectors", "c1_detrended_per_m",
           "c3_detrended_per_m", "proportional_nm", "derivative_nm", "integral_nm",
           "gravity_nm", "vibration_c1_nm", "vibration_c3_nm", "total_unlimited_nm", "total_nm",
           "dac_code", "torque_nm")
N_COLUMNS = len(COLUMNS)
# Why a compiled run stopped early.
OK, PLANT_FAILED, NO_GRAVITY_TORQUE = 0, 1, 2
CHUNK_TICKS = 250


@njit
def control_tick(k, T, references, spr, cparams, cstate, terms, sparams, sstate, sensed,
                 signals, rows):
    """Sense, control and actuate tick k (the plant's signals at t_k in ``signals``): its row
    into ``rows[k]``; returns the torque the drive delivers (N m), NaN when the controller
    found no gravity torque (the linkage cannot assemble there)."""
    sense_k(sparams, sstate, signals[0], signals[1], signals[3], sensed)
    reference = references[k]
    total = controller_step(cparams, cstate, reference * spr / (2.0 * math.pi),
                            sensed[O_SECTORS], sensed[O_ALPHA], sensed[O_C1], sensed[O_C3],
                            terms)
    if math.isnan(total):
        return math.nan
    code, torque = actuate_k(sparams, total)
    row = rows[k]
    row[0], row[1], row[2] = k, k * T, reference
    row[3], row[4], row[5], row[6] = signals[0], signals[1], signals[2], signals[3]
    row[7], row[8], row[9], row[10] = (sensed[O_DRIVE], sensed[O_COUNT], sensed[O_ADC1],
                                       sensed[O_ADC3])
    row[11], row[12], row[13], row[14] = (sensed[O_SECTORS], sensed[O_ALPHA], sensed[O_C1],
                                          sensed[O_C3])
    for i in range(16):
        row[15 + i] = terms[i]
    row[31], row[32] = code, torque
    return torque


@njit
def run_ticks(pf, pi, st, work, jl, pout, max_step, friction, cparams, cstate, terms, sparams,
              sstate, sensed, references, spr, T, k0, n_ticks, rows, signals, counts):
    """Ticks k0 .. k0 + n_ticks - 1 of the loop on an ERLS plant, rows into ``rows[k]``.

    ``signals`` holds the plant's alpha, C1, C2, C3 at the current tick on entry and exit;
    ``counts`` accumulates [plant steps, Newton iterations, steps of a failed tick].  Returns
    ``(ticks done, OK | PLANT_FAILED | NO_GRAVITY_TORQUE)``; a failed tick leaves no row.
    """
    for j in range(n_ticks):
        k = k0 + j
        torque = control_tick(k, T, references, spr, cparams, cstate, terms, sparams, sstate,
                              sensed, signals, rows)
        if math.isnan(torque):
            return j, NO_GRAVITY_TORQUE
        driven(pf, pi, st, work, jl, pout, torque, T, max_step, friction)
        counts[1] += pout[A_ITER]
        if pout[A_OK] != 1.0:
            counts[2] = pout[A_DONE]
            return j, PLANT_FAILED
        counts[0] += pout[A_DONE]
        for i in range(4):
            signals[i] = pout[A_ALPHA + i]
    return n_ticks, OK


@njit
def run_modal_ticks(prows, settings, st, work, pout, cparams, cstate, terms, sparams, sstate,
                    sensed, references, spr, T, k0, n_ticks, rows, signals, counts):
    """:func:`run_ticks` on a modal ERLS plant
    (:func:`model_builder.erls_modal.kernels.modal_tick`); ``counts`` accumulates [plant steps,
    the last torque (N m), steps of a failed tick]."""
    for j in range(n_ticks):
        k = k0 + j
        torque = control_tick(k, T, references, spr, cparams, cstate, terms, sparams, sstate,
                              sensed, signals, rows)
        if math.isnan(torque):
            return j, NO_GRAVITY_TORQUE
        counts[1] = torque + modal_tick(prows, settings, st, work, pout, torque, T)
        if pout[M_OK] != 1.0:
            counts[2] = pout[M_DONE]
            return j, PLANT_FAILED
        counts[0] += pout[M_DONE]
        for i in range(4):
            signals[i] = pout[M_ALPHA + i]
    return n_ticks, OK


def compilable(loop: ControlLoop) -> bool:
    """Whether :func:`run` can drive ``loop``: an ERLS or modal ERLS plant, simulated sensors,
    no twins."""
    return (isinstance(loop.plant, (ErlsPlant, ModalErlsPlant))
            and type(loop.sensors) is SimulatedSensors and not loop.twins)


def run(loop: ControlLoop, n_ticks: int, stop: Callable[[], bool] = lambda: False
        ) -> tuple[np.ndarray, str, str]:
    """``n_ticks`` ticks of a reset ``loop`` (:func:`compilable`) by the compiled loop.

    Returns ``(rows, status, message)``: one row of :data:`COLUMNS` per completed tick,
    ``"completed"``, ``"failed"`` (the plant's or controller's message) or ``"interrupted"``.
    The loop, its plant, sensors and controller are left where the run stopped.
    """
    plant, sensors, controller = loop.plant, loop.sensors, loop.controller
    T = loop.sampling_time_s
    modal = isinstance(plant, ModalErlsPlant)
    if modal:
        rows_p, st, work, pout = plant.kernel_arrays()
        settings = plant.settings(T)
    else:
        arrays = plant.kernel_arrays()
        friction = plant.friction_parameters(T)
    references = sampled(loop.reference, np.arange(loop.k + n_ticks) * T)
    rows = np.zeros((loop.k + n_ticks, N_COLUMNS))
    m = loop.measurement
    signals = np.array([m.alpha_rad, m.c1_per_m, m.c2_per_m, m.c3_per_m])
    sensors.state[D_SECTORS] = loop.sectors
    sensed, counts = np.zeros(8), np.zeros(3)
    spr = float(loop.signals.encoder_sectors_per_rev)
    start, k, status, message, why = loop.k, loop.k, "completed", "", OK
    while k < start + n_ticks:
        if stop():
            status = "interrupted"
            break
        chunk = min(CHUNK_TICKS, start + n_ticks - k)
        loop_args = (controller.parameters, controller.state, controller.terms,
                     sensors.parameters, sensors.state, sensed, references, spr, T, k, chunk,
                     rows, signals, counts)
        if modal:
            done, why = run_modal_ticks(rows_p, settings, st, work, pout, *loop_args)
        else:
            done, why = run_ticks(*arrays, friction, *loop_args)
        k += done
        if why != OK:
            status = "failed"
            break
    if modal:
        plant.account(k - start, T, int(counts[0]), float(counts[1]))
    else:
        plant.account(k - start, T, int(counts[0]), int(counts[1]))
    if why == PLANT_FAILED:
        message = plant.fail(int(counts[2]), T)
    elif why == NO_GRAVITY_TORQUE:
        message = (f"the linkage cannot assemble at crank angle "
                   f"{math.degrees(sensed[O_ALPHA]):.3f} deg")
    loop.adopt(k, int(sensors.state[D_SECTORS]),
               Measurement(k * T, *map(float, signals)))
    if status == "failed":
        loop.status, loop.message = "failed", f"tick {k} (t = {k * T:.4f} s): {message}"
    return rows[start:k], status, message


def records(rows: np.ndarray) -> tuple[TickRecord, ...]:
    """The :class:`~twin.loop.discrete.TickRecord` of every row (as the Python loop makes them, without
    drawing points)."""
    out = []
    for r in rows.tolist():
        k, t = int(r[0]), r[1]
        terms = r[15:31]
        terms[1] = int(terms[1])
        out.append(TickRecord(k, t, r[2], Measurement(t, r[3], r[4], r[5], r[6]), r[7],
                              SensorFrame(int(r[8]), int(r[9]), int(r[10])),
                              DecodedSensors(int(r[11]), r[12], r[13], r[14]),
                              TorqueTerms(*terms), int(r[31]), r[32]))
    return tuple(out)
