"""The divergence monitor on recorded frames of the emulated rig: each fault on the right
channel with the right cause within its deadline, and the default profile's bounded differences
from the twin (stiffer links by 1.1-1.3 %, friction, gauge noise) raising nothing."""

import math

import pytest

from hil.rig_profile import load_rig_profile
from hil.signals import adc_to_curvature
from tests.rig_frames import CONFIG, record, watch, watched

FAULT_AT_S = 3.0          # at rest near alpha = 0, 0.9 s after the step back at 2.1 s
DEADLINE_S = {"sensor": 0.2, "actuator": 0.5, "stiffness": 1.0, "load": 1.0}


@pytest.mark.parametrize("fault, channel, cause, where", [
    ("gauge-bias=C3:+0.02", "C3", "sensor", "C3"),
    ("encoder-glitch=100", "alpha", "sensor", "encoder"),
    ("torque-gain=-15%", "torque", "actuator", "drive"),
    ("follower-stiffness=-10%", "C3", "stiffness", "follower"),
    ("tip-mass=+0.05kg", "C1", "load", "tip"),
])
def test_each_fault_is_named_in_time(fault, channel, cause, where):
    events = watch(record(FAULT_AT_S + 1.5, (f"{fault}@{FAULT_AT_S}",)))
    assert events, "nothing was flagged"
    first = events[0]
    assert (first.cause, first.where) == (cause, where), first
    assert first.channel == channel or first.cause == "load"
    assert FAULT_AT_S - 1e-9 <= first.t <= FAULT_AT_S + DEADLINE_S[cause]


def test_the_estimates_are_the_faults():
    """The diagnosed sizes: the bias and the miscount exactly (a jump), the drive gain and the
    follower's EJ from the torque and static-curvature shifts within their noise."""
    sizes = {}
    for fault in ("gauge-bias=C3:+0.02", "encoder-glitch=100", "torque-gain=-15%",
                  "follower-stiffness=-10%"):
        first = watch(record(FAULT_AT_S + 1.0, (f"{fault}@{FAULT_AT_S}",)))[0]
        sizes[fault] = first.estimate
    assert sizes["gauge-bias=C3:+0.02"]["offset"] == pytest.approx(0.02, abs=3e-4)
    assert sizes["encoder-glitch=100"]["offset"] == pytest.approx(100, abs=1)
    assert sizes["torque-gain=-15%"]["torque_gain"] == pytest.approx(0.85, abs=0.03)
    assert sizes["follower-stiffness=-10%"]["ej_factor"] == pytest.approx(0.9, abs=0.03)


def test_the_default_profile_raises_nothing():
    """10 s of the back-and-forth reference on the default profile: no event."""
    assert watch(record(10.0)) == []


@pytest.mark.parametrize("fault, channel, size", [
    ("gauge-bias=C3:+0.02", "c3_per_m", 0.02), ("encoder-glitch=100", "alpha", 100.0)])
def test_a_sensor_offset_is_confirmed_and_nothing_more_is_raised(fault, channel, size):
    """The spike's one-frame offset is corrected by the median over the next classify_s: the
    twin then takes out the fault's size, to the gauge's noise on that median (1.25 sigma /
    sqrt(n) for a median of n, four of them) and half an ADC step, or exactly a miscount; the
    2.5 s after raise nothing more."""
    lockstep = watched(record(FAULT_AT_S + 2.5, (f"{fault}@{FAULT_AT_S}",)))
    assert [e.cause for e in lockstep.events] == ["sensor"]
    total = lockstep.twin.sensor_offsets[channel]
    if channel == "alpha":
        assert total == size
        return
    n = round(CONFIG.monitor.classify_s / CONFIG.sampling_time_s)
    sigma = load_rig_profile().gauge_noise_per_m[1]
    lsb = adc_to_curvature(1, 3, CONFIG.signals) - adc_to_curvature(0, 3, CONFIG.signals)
    assert total == pytest.approx(size, abs=4 * 1.25 * sigma / math.sqrt(n) + abs(lsb) / 2)
    assert any("corrected" in note for note in lockstep.accommodations)


@pytest.mark.slow
def test_frames_the_host_skipped_are_not_a_frequency_change():
    """A host that falls behind takes the newest frame and skips the ones before (a loaded
    machine: 1 in 20 here, from 13 s on, after the follower's nominal ringing is learned).
    The twin bridges them, and the frequency tracker must keep its time axis: read as
    consecutive samples, 5 % fewer samples per cycle is a follower 5 % stiffer (an EJ +10 %
    event, measured before the tracker filled the skipped ticks)."""
    frames = record(26.0)
    kept = [f for k, f in enumerate(frames) if f.t_s <= 13.0 or k % 20]
    assert watch(kept) == []


@pytest.mark.parametrize("stopped", [(2.15, 2.2), (4.2, 4.5), (6.25, 6.5)],
                         ids=["mid-motion", "ringing", "settling"])
def test_a_braked_stop_and_restart_of_the_drive_raises_nothing(stopped):
    """The host's safe state after a silence (STOP: the brake holds the crank, 50 ms after a
    reversal while it moves fast, or as the links ring; then the drive is enabled again) is not
    a change of the rig: the twin re-initialises while the drive is off, the detectors hold while
    it converges again, and the ringing after the re-enabling jump is not judged against the
    closed-loop ringing of the steps."""
    assert watch(record(9.0, stopped=stopped)) == []
