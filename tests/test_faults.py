"""The fault parser: what each text means, and a clear error naming every text it refuses."""

import pytest

from model_builder.errors import TwinError
from hil.faults import (NO_FAULTS, DelayFault, EncoderGlitchFault, FaultError,
                        GaugeBiasFault, PacketLossFault, SilenceFault, StiffnessFault,
                        TipMassFault, TorqueGainFault, parse_fault, parse_faults)

GOOD = [
    ("follower-stiffness=-10%@1.5", StiffnessFault("follower", 0.9, 1.5, "")),
    ("crank-stiffness=+5%@250ms", StiffnessFault("crank", 1.05, 0.25, "")),
    ("coupler-stiffness=20%", StiffnessFault("coupler", 1.2, 0.0, "")),
    ("tip-mass=+0.05kg@2", TipMassFault(0.05, 2.0, "")),
    ("tip-mass=-20g@2s", TipMassFault(-0.02, 2.0, "")),
    ("torque-gain=-15%@0.5", TorqueGainFault(0.85, 0.5, "")),
    ("torque-gain=-100%@1", TorqueGainFault(0.0, 1.0, "")),
    ("gauge-bias=C3:+0.02@1", GaugeBiasFault(3, 0.02, 1.0, "")),
    ("gauge-bias=c1:-1e-3/m", GaugeBiasFault(1, -1e-3, 0.0, "")),
    ("encoder-glitch=100@3", EncoderGlitchFault(100, 3.0, "")),
    ("encoder-glitch=-7@3", EncoderGlitchFault(-7, 3.0, "")),
    ("packet-loss=5%", PacketLossFault(0.05, 0.0, "")),
    ("packet-loss=100%@4", PacketLossFault(1.0, 4.0, "")),
    ("delay=3ms", DelayFault(3e-3, 0.0, "")),
    ("delay=0.01s@1", DelayFault(0.01, 1.0, "")),
    ("silence@2.5", SilenceFault(0.5, 2.5, "")),
    ("silence", SilenceFault(0.5, 0.0, "")),
    ("silence=0.3s@2", SilenceFault(0.3, 2.0, "")),
    ("silence=250ms", SilenceFault(0.25, 0.0, "")),
]

BAD = [
    ("stiffness=-10%@1", "expected a fault name"),
    ("Follower-stiffness=-10%", "expected name"),
    ("follower-stiffness", "expected a value"),
    ("follower-stiffness=-10@1", "expected a percentage"),
    ("follower-stiffness=-100%", "above -100 %"),
    ("torque-gain=-120%", "at least -100 %"),
    ("tip-mass=0.05@1", "unit \\(kg or g\\)"),
    ("tip-mass=0.05lb", "unit"),
    ("gauge-bias=C2:+0.02@1", "C1 or C3"),
    ("gauge-bias=+0.02@1", "channel:curvature"),
    ("encoder-glitch=1.5@1", "whole number"),
    ("encoder-glitch=0@1", "non-zero"),
    ("packet-loss=0.05", "percentage"),
    ("packet-loss=150%", "\\[0, 100\\] %"),
    ("delay=3", "unit \\(ms or s\\)"),
    ("delay=-3ms", "delay >= 0"),
    ("silence=1@2", "duration > 0 with its unit \\(ms or s\\)"),
    ("silence=0s@2", "duration > 0"),
    ("silence=-1s@2", "duration > 0"),
    ("silence=@2", "duration > 0"),
    ("silence=1e999s", "finite number"),
    ("follower-stiffness=-10%@soon", "time after '@'"),
    ("follower-stiffness=-10%@-1", "time >= 0"),
    ("follower-stiffness=-10%@1h", "time after '@'"),
    ("follower-stiffness=1e999%@1", "finite number"),
    ("tip-mass=1e999kg", "finite number"),
    ("silence@1e999", "finite number"),
]


@pytest.mark.parametrize("text, expected", GOOD)
def test_good_faults(text, expected):
    fault = parse_fault(text)
    assert type(fault) is type(expected)
    for name, value in vars(expected).items():
        if name == "text":
            assert fault.text == text
        elif isinstance(value, float):
            assert getattr(fault, name) == pytest.approx(value, rel=1e-12, abs=1e-15)
        else:
            assert getattr(fault, name) == value


@pytest.mark.parametrize("text, problem", BAD)
def test_bad_faults_name_the_text(text, problem):
    with pytest.raises(FaultError, match=problem) as info:
        parse_faults(text)
    assert isinstance(info.value, TwinError)
    assert repr(text) in str(info.value)
    assert info.value.text == text


def test_several_faults_at_once_are_sorted_by_time():
    plan = parse_faults(["tip-mass=+0.05kg@2, follower-stiffness=-10%@1", "packet-loss=5%",
                         "delay=3ms,silence@4", "encoder-glitch=100@2"])
    assert [f.at_s for f in plan.physical] == [1.0, 2.0, 2.0]
    assert isinstance(plan.physical[1], TipMassFault)      # equal times keep the written order
    assert plan.packet_loss.fraction == pytest.approx(0.05)
    assert plan.delay.delay_s == pytest.approx(3e-3)
    assert plan.silence.at_s == 4.0
    assert len(plan.texts) == 6


def test_network_faults_may_be_given_once():
    with pytest.raises(FaultError, match="one fault of this kind.*'packet-loss=5%'"):
        parse_faults("packet-loss=5%,packet-loss=10%@2")


def test_physical_faults_of_one_kind_compose():
    plan = parse_faults("torque-gain=-10%@1,torque-gain=-10%@2")
    assert [f.factor for f in plan.physical] == pytest.approx([0.9, 0.9])


def test_no_faults():
    assert parse_faults("") == NO_FAULTS
    assert parse_faults([]) == NO_FAULTS
    with pytest.raises(FaultError, match="'silence@1,,delay=3ms': expected a fault between"):
        parse_faults("silence@1,,delay=3ms")
