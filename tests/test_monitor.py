"""The divergence monitor on hand-made residual streams: each detector at its configured
threshold, a mismatch present from the start told from a fault, and a monitor that stays
sighted after an event.

The stream is the lockstep reference's as the monitor sees it, made by hand (no rig, no twin):
the crank rests at 0 deg (holding torque 1.23 N m, the twin's C1 -0.033 and C3 0.0053 1/m) and
at 45 deg (0.8 N m, -0.016 and 0.0015 1/m), moving every 2 s from 0.1 s on with a torque kick of
3 N m for 10 ms; the gauges' and the torque's residuals carry a dither of period three (-a, 0,
+a; C1 5e-5, C3 2e-5 1/m, d 0.002 N m), below the spec's noise floors, so that the noise levels
the monitor learns are those floors (alpha 0.5 sector, C1 1e-4, C3 5e-5 1/m, d 0.005 N m), the
median over any window of seven frames or more is zero, and an average over eight frames is
within a/8 of zero: each detector's timing is known to a frame.  The thresholds are those of the spec's ``[monitor]`` table (spike 25 noise
levels, CUSUM drift 1 and threshold 60 on the 8-frame average, torque 0.06 N m for 50 ms,
frequency 3 %, the floors), and every test fails when one of them is off by a factor of 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from twin.lockstep.baseline import ResidualModel
from twin.lockstep.divergence import DivergenceMonitor
from twin.lockstep.observer import TwinTick
from twin.loop.configuration import load_configuration

SETTINGS = load_configuration().monitor
T = 0.002
POSES = {0: (1.23, -0.033, 0.0053), 45: (0.8, -0.016, 0.0015)}   # holding torque, twin C1, C3
DITHER = (0.0, 5e-5, 2e-5, 0.002)          # alpha sectors, C1, C3 1/m, d N m
TWIN_HZ = (76.0, 51.0, 36.0)
RINGING_RATIO = 0.88                         # the follower's closed-loop ringing / twin's mode
FLOOR = (0.5, 1e-4, 5e-5, 0.005)             # what the monitor learns: the noise floors
SIGMA_C3 = FLOOR[2]
CLASSIFY_S = 0.15


@dataclass
class Stream:
    """What is added to the nominal stream, as functions of t (s)."""

    residual: object = None          # t, pose, frame -> (4,) added to the dither
    measured_c3: object = None       # t, since the last kick, the kick's sign -> C3 (1/m)
    silence: tuple[float, float] | None = None   # no frames in [a, b); the drive re-enabled
                                                 # over the first 3 frames after it
    alpha: object = None             # t -> the twin's crank angle (rad); default at rest, 0


def pose_at(t: float) -> int:
    return 0 if t < 0.1 or int((t - 0.1) // 2.0) % 2 == 1 else 45


def kick_at(t: float) -> float:
    """The kick's torque (N m) at t: +3 for 10 ms after each move up, -3 after each down."""
    if t < 0.1:
        return 0.0
    since = (t - 0.1) % 2.0
    return (3.0 if pose_at(t) == 45 else -3.0) if since < 0.01 else 0.0


def last_kick(t: float) -> float:
    return 0.1 + 2.0 * math.floor((t - 0.1) / 2.0) if t >= 0.1 else -math.inf


def run(duration_s: float, stream: Stream = Stream(), settings=SETTINGS) -> DivergenceMonitor:
    """Feed the monitor ``duration_s`` of the hand-made stream; the monitor afterwards.

    The twin's part is played too: after a sensor's spike or a drive fault the twin takes the
    estimate in (:meth:`~twin.lockstep.observer.LockstepTwin.accommodate`), and its residual
    returns by that much."""
    monitor = DivergenceMonitor(settings, T)
    taken_in = np.zeros(4)
    n_corrections = 0
    for k in range(round(duration_s / T) + 1):
        t = k * T
        tracking = True
        if stream.silence is not None:
            a, b = stream.silence
            if a <= t < b:
                continue
            tracking = not b <= t < b + 3 * T - 1e-9
        torque, c1, c3 = POSES[pose_at(t)]
        residual = (k % 3 - 1) * np.array(DITHER)
        if stream.residual is not None:
            residual = residual + stream.residual(t, pose_at(t))
        residual = residual - taken_in
        ringing = 0.0
        since = t - last_kick(t)
        if since >= 0.0 and math.isfinite(since):
            f_hz = (stream.measured_c3(t) if stream.measured_c3 else 1.0) * RINGING_RATIO * 36.0
            ringing = 1e-3 * math.exp(-since / 0.1) * math.sin(2 * math.pi * f_hz * since)
        alpha = stream.alpha(t) if stream.alpha else 0.0
        tick = TwinTick(t, (alpha, c1, c3), 0.0, (0.0, 0.0, 0.0), tuple(residual[:3]),
                        (1.0, 1e-4, 1e-4), float(residual[3]), torque + kick_at(t), alpha, c1,
                        0.0, c3, TWIN_HZ, tracking)
        for event in monitor.update(tick, c1, c3 + ringing):
            if event.kind == "spike":
                taken_in[("alpha", "C1", "C3").index(event.channel)] += event.estimate["offset"]
            if event.cause == "actuator":
                taken_in[3] += event.magnitude
        for correction in monitor.corrections[n_corrections:]:
            taken_in[("alpha", "C1", "C3").index(correction.channel)] += correction.delta
        n_corrections = len(monitor.corrections)
    return monitor


def faults(monitor: DivergenceMonitor) -> list:
    return [e for e in monitor.events if e.kind != "model-mismatch"]


def step(at_s: float, channel: int, size: float):
    def residual(t, pose):
        out = np.zeros(4)
        if t >= at_s:
            out[channel] = size
        return out
    return residual


# --- nominal ---------------------------------------------------------------------------------

def test_the_nominal_stream_raises_nothing():
    """Twelve seconds of the reference with nothing changed: no event, and the noise levels
    learned are the floors."""
    monitor = run(12.0)
    assert monitor.events == []
    assert monitor.noise.sigma == pytest.approx(np.array(FLOOR), rel=1e-12)


# --- each detector at its threshold ------------------------------------------------------------

@pytest.mark.parametrize("factor, flagged", [(1.4, True), (0.7, False)])
def test_a_spike_is_one_frame_beyond_25_noise_levels(factor, flagged):
    """C3 jumps for one frame at 5 s by 1.4 or 0.7 times 25 noise levels: a spike on C3 at that
    frame (its offset taken out, then put back by the confirmation a glitch that went away
    gets, which raises nothing itself), or nothing (the jump is gone before an average of 8
    frames could carry a CUSUM to its threshold, and its median over the evidence window is
    zero)."""
    size = factor * 25.0 * SIGMA_C3

    def once(t, pose):
        out = np.zeros(4)
        if abs(t - 5.0) < T / 2:
            out[2] = size
        return out
    monitor = run(6.0, Stream(residual=once))
    events = faults(monitor)
    if not flagged:
        assert events == []
        return
    (event,) = events
    assert (event.kind, event.cause, event.channel) == ("spike", "sensor", "C3")
    assert event.t == pytest.approx(5.0, abs=T / 2)
    assert event.estimate["offset"] == pytest.approx(size, abs=DITHER[2] * 1.001)
    (correction,) = monitor.corrections
    assert correction.delta == pytest.approx(-event.estimate["offset"], abs=DITHER[2] * 1.001)


def test_the_cusum_alarms_after_threshold_over_shift_minus_drift():
    """C3 steps at 5 s by 3 noise levels of the 8-frame average: the average ramps up over 8
    frames (its CUSUM gains 3 k / 8 - 1 on the k-th, 5.5 in all), then 3 - 1 = 2 a frame, so
    the sum passes 60 on the 36th frame (a threshold of 30 or 120: the 21st or 66th; a drift of
    0.5 or 2: the 29th or past the 60th).  The event comes after the evidence window, classify_s
    later, and names the follower (C3 alone at 45 deg, by 3.5 % of its static curvature)."""
    averaged = 1.0 / math.sqrt(8)                # the alternating dither averages out
    size = 3.0 * SIGMA_C3 * averaged
    events = faults(run(6.0, Stream(residual=step(5.0, 2, size))))
    (event,) = events
    assert (event.cause, event.where, event.channel) == ("stiffness", "follower", "C3")
    alarm_frames = round((event.t - CLASSIFY_S - 5.0) / T)
    assert 35 <= alarm_frames <= 37
    assert event.estimate["ej_factor"] == pytest.approx(1.0 / (1.0 + size / POSES[45][2]),
                                                        rel=1e-3)


@pytest.mark.parametrize("factor, flagged", [(1.4, True), (0.7, False)])
def test_the_torque_detector_is_0_06_nm_held_50_ms(factor, flagged):
    """The torque disturbance steps at 5 s by 1.4 or 0.7 times 0.06 N m: a drive fault (d alone)
    raised after 50 ms plus the evidence window, its gain the shift over the holding torque; or
    nothing."""
    size = factor * 0.06
    events = faults(run(6.0, Stream(residual=step(5.0, 3, size))))
    if not flagged:
        assert events == []
        return
    (event,) = events
    assert (event.cause, event.where, event.channel) == ("actuator", "drive", "torque")
    assert event.t - 5.0 == pytest.approx(0.05 + CLASSIFY_S, abs=1.5 * T)
    assert event.estimate["torque_gain"] == pytest.approx(1.0 + size / POSES[45][0], rel=1e-3)


@pytest.mark.parametrize("factor, flagged", [(1.5, True), (0.7, False)])
def test_the_frequency_watch_flags_3_percent_on_the_median_of_three(factor, flagged):
    """The follower rings at 0.88 of the twin's mode after every kick; from 12 s on at
    (1 - 0.045) or (1 - 0.021) of that.  The first three kicks of each direction set the
    nominal ratio (up at 0.1, 4.1, 8.1 s; down at 2.1, 6.1, 10.1 s); the changed ones are judged
    by the median of the last three like kicks: the third changed kick up (12.1, 16.1, 20.1 s)
    brings the event, 0.3 s of ringing after it."""
    change = factor * 0.03

    def ratio(t):
        return 1.0 - change if t >= 12.0 else 1.0
    events = faults(run(21.0, Stream(measured_c3=ratio)))
    if not flagged:
        assert events == []
        return
    event = events[0]
    assert (event.kind, event.cause, event.where) == ("frequency", "stiffness", "follower")
    assert event.t == pytest.approx(20.1 + 0.3, abs=0.01)
    assert event.magnitude == pytest.approx(-change, abs=0.003)


# --- mismatch is not a fault ---------------------------------------------------------------------

def mismatch(t, pose):
    """A follower 4.76 % softer than the twin's from the start: C3 bends 5 % more than the
    twin's at every pose."""
    return np.array([0.0, 0.0, 0.05 * POSES[pose][2], 0.0])


def test_a_divergence_from_the_start_is_one_model_mismatch_naming_the_follower():
    """The follower's mismatch shows at every pose change as a C3 change of 0.05 times the
    twin's static curvature difference (1.9e-4 1/m: 7 noise levels of the average).  Learned
    over the first 3 s (both poses), it is reported once, at 3 s, with its size, and nothing
    else is raised over 20 s of moves."""
    monitor = run(20.0, Stream(residual=mismatch))
    (event,) = monitor.events
    assert (event.kind, event.cause, event.where) == ("model-mismatch", "model", "follower")
    assert event.t == pytest.approx(SETTINGS.mismatch_s, abs=T)
    assert event.estimate["follower_ej_change"] == pytest.approx(1 / 1.05 - 1, abs=2e-3)
    assert "twin calibrate" in event.detail


def test_a_silence_pauses_the_learning_instead_of_cutting_it_short():
    """The rig silent from 2.5 to 3.0 s, its drive re-enabled over three frames, the re-tracked
    twin settling for 0.5 s: the first seconds' learning pauses from the last frame before the
    silence (2.498 s) to the end of the settling (0.5 s after the last frame with the drive
    off, 3.504 s) and ends when it has seen ``mismatch_s`` of tracked frames, at 2.8 + 1.004 s
    -- both poses, as without the silence
    (the same follower mismatch, the same size) -- not at 3.5 s on 0.1 s of quiet frames of
    the second pose (the false ``model-mismatch`` of the torque on a busy machine)."""
    monitor = run(6.0, Stream(residual=mismatch, silence=(2.5, 3.0)))
    (event,) = monitor.events
    assert (event.kind, event.cause, event.where) == ("model-mismatch", "model", "follower")
    assert event.t == pytest.approx(SETTINGS.mismatch_s + 3.502 - 2.498, abs=T / 2)
    assert event.estimate["follower_ej_change"] == pytest.approx(1 / 1.05 - 1, abs=2e-3)


def test_a_mismatch_slopes_standard_error_is_its_scatter_over_noise_draws():
    """The reference model's slope on residuals whose noise is correlated as the quiet
    residuals are (-0.6 at one frame: quantisation, differenced; a slow part over ~20 frames:
    the observer's memory), two rest poses: the standard error it states is the scatter of the
    slope over 200 draws of that noise, within 20 % (the count of one independent sample per 8
    frames stated 10 times the scatter on the issue's rig; that would fail here)."""
    rng = np.random.default_rng(21)
    n = 1400
    x = np.where(np.arange(n) < 800, 0.01, -0.025)      # the twin's C1 at two poses (1/m)
    x = x + 1e-4 * rng.standard_normal(n)
    quiet = np.ones(n, bool)
    quiet[780:840] = False                               # the move between them
    slopes, stated = [], []
    for _ in range(200):
        white = rng.standard_normal(n + 1)
        quantised = white[1:] - white[:-1]               # -0.5 at one frame
        slow = np.convolve(rng.standard_normal(n + 40), np.ones(20) / math.sqrt(20), "valid")
        e = 1e-4 * (quantised + 0.5 * slow[:n])
        model = ResidualModel()
        r = np.zeros((n, 4))
        r[:, 1] = -0.01 * x + e
        X = np.column_stack([np.full(n, 1.0), x, np.zeros(n), np.full(n, 1.0),
                             np.zeros((n, 2))])
        model.fit(r, X, quiet)
        slopes.append(model.slope[1])
        stated.append(model.slope_std[1])
    assert np.mean(slopes) == pytest.approx(-0.01, abs=3 * np.std(slopes) / math.sqrt(200))
    assert np.median(stated) == pytest.approx(np.std(slopes), rel=0.2)


def test_the_same_divergence_learned_at_one_pose_is_a_fault_at_the_next():
    """What tells the two apart is the model of the residuals over the poses: the same stream
    with the mismatch learned on the first second only (one pose: an offset) raises a fault at
    the move back to 0 deg (2.1 s) -- the t = 2.5 s false alarm of an uncalibrated twin."""
    learn = replace(SETTINGS, mismatch_s=SETTINGS.learn_s)
    events = faults(run(4.0, Stream(residual=mismatch), learn))
    assert events and 2.1 < events[0].t < 2.6


def test_a_fault_after_the_mismatch_is_flagged_with_its_own_cause():
    """On the mismatched follower, the drive's gain drops at 5 s: one mismatch, then the drive
    within its deadline."""
    def both(t, pose):
        return mismatch(t, pose) + step(5.0, 3, -0.12)(t, pose)
    monitor = run(7.0, Stream(residual=both))
    kinds = [(e.kind, e.cause) for e in monitor.events]
    assert kinds == [("model-mismatch", "model"), ("disturbance", "actuator")]
    assert monitor.events[1].t - 5.0 <= 0.5


# --- a drive friction the spec lacks is a mismatch, not a fault --------------------------------

MOVE_S = 0.3                      # the crank's travel between the poses (peak 4.1 rad/s)
COULOMB_NM = 0.08                 # beyond the torque threshold: a fault at every move if judged
OBSERVER_LAG_S = 0.02             # d follows a torque step of the shaft within ~20 ms


def moving_crank(t: float) -> float:
    """The twin's crank angle (rad): from one pose to the other over ``MOVE_S`` after each
    reference change (its rate a half sine, 4.1 rad/s at its peak), at rest between."""
    since = t - last_kick(t)
    start, end = (0.0, math.pi / 4) if pose_at(t) == 45 else (math.pi / 4, 0.0)
    if not math.isfinite(since):
        return 0.0
    return start + (end - start) * 0.5 * (1.0 - math.cos(math.pi * min(1.0, since / MOVE_S)))


def crank_rate(t: float) -> float:
    """The rate of :func:`moving_crank` (rad/s)."""
    since = t - last_kick(t)
    if not math.isfinite(since) or since >= MOVE_S:
        return 0.0
    sign = 1.0 if pose_at(t) == 45 else -1.0
    return sign * math.pi / 4 * math.pi / (2 * MOVE_S) * math.sin(math.pi * since / MOVE_S)


class Coulomb:
    """The torque disturbance of a Coulomb friction the spec lacks, as the observer estimates
    it: the shaft's -Tc tanh(w / w_s) (the spec's smoothing w_s = 0.2 rad/s; the rate beyond
    twice it over all but a move's first and last 10 ms) followed at first order over
    ``OBSERVER_LAG_S``.  Called frame after frame (it keeps the lag's state)."""

    def __init__(self, coulomb_nm: float = COULOMB_NM) -> None:
        self.coulomb_nm = coulomb_nm
        self.d = 0.0

    def __call__(self, t: float, pose: int) -> np.ndarray:
        shaft = -self.coulomb_nm * math.tanh(crank_rate(t) / 0.2)
        a = math.exp(-T / OBSERVER_LAG_S)
        self.d = a * self.d + (1.0 - a) * shaft
        return np.array([0.0, 0.0, 0.0, self.d])


def test_a_friction_the_spec_lacks_is_one_mismatch_and_raises_nothing_at_later_moves():
    """A Coulomb friction of 0.08 N m the spec lacks: d at -+0.08 N m through every move (beyond
    the 0.06 N m torque threshold for 0.3 s: a drive fault at each move if judged as before).
    Fitted over the first 2.8 s (a move up and a move down), it is reported once, at 2.8 s, as
    a ``model-mismatch`` naming ``motor.coulomb_friction_nm`` with its size (to 3 %: the
    monitor differences the twin's crank angle over a frame, half a frame behind the rate the
    friction follows) and the advice to calibrate; the eight moves of the next 17 s raise
    nothing."""
    monitor = run(20.0, Stream(residual=Coulomb(), alpha=moving_crank))
    (event,) = monitor.events
    assert (event.kind, event.cause, event.where, event.channel) == (
        "model-mismatch", "model", "drive", "torque")
    assert event.t == pytest.approx(SETTINGS.mismatch_s, abs=T)
    assert event.estimate["coulomb_friction_nm_change"] == pytest.approx(COULOMB_NM, rel=0.03)
    assert "motor.coulomb_friction_nm" in event.detail
    assert "twin calibrate" in event.detail


@pytest.mark.parametrize("onset_s", [4.8, 6.15])
def test_a_torque_gain_change_after_the_friction_mismatch_is_a_drive_fault(onset_s):
    """On the same friction, the drive's gain drops by 15 % at rest 2 s after the mismatch
    report (4.8 s), or during the move of 6.1 s: d moves by -0.15 times the applied torque
    (-0.12 N m at 45 deg, -0.18 N m at 0 deg), which the friction does not explain (it follows
    the rate, not the torque, and is zero at rest): flagged within 1 s as ``actuator (drive)``
    on the torque, its gain 0.85 to 2 %."""
    friction = Coulomb()

    def both(t, pose):
        out = friction(t, pose)
        if t >= onset_s:
            out[3] += -0.15 * (POSES[pose][0] + kick_at(t))
        return out
    monitor = run(onset_s + 1.5, Stream(residual=both, alpha=moving_crank))
    assert [e.kind for e in monitor.events][0] == "model-mismatch"
    first = faults(monitor)[0]
    assert (first.cause, first.where, first.channel) == ("actuator", "drive", "torque")
    assert onset_s <= first.t <= onset_s + 1.0
    assert first.estimate["torque_gain"] == pytest.approx(0.85, abs=0.02)


# --- re-baselining keeps the monitor sighted ------------------------------------------------------

def test_a_second_and_a_third_fault_after_the_first_are_flagged():
    """The follower softens at 5 s (C3 + 2.7 % of its static curvature), the drive's gain drops
    at 5.5 s and C3's gauge takes a bias of 0.01 1/m at 6.0 s: each is flagged with its own cause, within 1 s of its
    onset -- no channel is held after the first (a blind hold of 2.5 s missed the other two) --
    and after the stiffness change is taken as the new normal, the next move to 45 deg
    (6.1 s), where it is 4 times smaller, raises nothing more."""
    def three(t, pose):
        out = np.zeros(4)
        if t >= 5.0:
            out[2] += 0.027 * POSES[pose][2]
        if t >= 5.5:
            out[3] += -0.12
        if t >= 6.0:
            out[2] += 0.01
        return out
    events = faults(run(8.0, Stream(residual=three)))
    assert [(e.cause, e.where) for e in events] == [
        ("stiffness", "follower"), ("actuator", "drive"), ("sensor", "C3")]
    for event, onset in zip(events, (5.0, 5.5, 6.0)):
        assert onset <= event.t <= onset + 1.0, event


def test_a_load_seen_again_does_not_hold_the_next_one_beyond_the_first_reports_window():
    """A tip mass at 5.0 s (45 deg: the crank sags 3 sectors, C1 -1e-3 1/m, d -0.03 N m; at
    0 deg half as much again, as the pose changes the sag) is reported once; seen again at the
    move to 0 deg (6.1 s) it is the same change, not reported.  A second tip mass at 7.9 s,
    2.9 s after the first report (beyond the 2.5 s hold), is a load of its own: flagged
    within 1 s (the re-sighting must not restart the hold; it did, and every re-sighting
    after it: rig 11 of the campaign held a 57 g tip mass 2.3 s after a follower change)."""
    load = np.array([-3.0, -1e-3, 0.0, -0.03])

    def two_masses(t, pose):
        scale = 1.0 if pose == 45 else 1.5
        return load * scale * ((t >= 5.0) + (t >= 7.9))
    events = faults(run(9.5, Stream(residual=two_masses)))
    loads = [e for e in events if (e.cause, e.where) == ("load", "tip")]
    assert 5.0 <= loads[0].t <= 6.0
    assert any(7.9 <= e.t <= 8.9 for e in loads), [e.summary for e in events]
