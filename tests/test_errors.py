"""Bad input raises a TwinError that is also a ValueError (as scipy's and python-control's do)."""

import pytest

from hil.endpoints import ProtocolConfigError, parse_rig_url
from hil.faults import FaultError, parse_fault
from hil.protocol import Command, CommandBits, MessageRangeError, encode_command
from model_builder.erls import ErlsPlant
from model_builder.errors import ArgumentError, SpecError, TwinError
from model_builder.spec import load_spec, spec_from_dict


@pytest.mark.parametrize("call, error", [
    (lambda: spec_from_dict({"name": 3}), SpecError),
    (lambda: ErlsPlant(load_spec(), (0, 1, 1)), ArgumentError),
    (lambda: parse_fault("stiffness crank -300% at 1s"), FaultError),
    (lambda: parse_rig_url("tcp://127.0.0.1:9000"), ProtocolConfigError),
    (lambda: encode_command(Command(0, 0, 0, 1 << 12, CommandBits.ENABLE)), MessageRangeError),
])
def test_input_errors_are_value_errors(call, error):
    with pytest.raises(ValueError) as info:
        call()
    assert isinstance(info.value, error) and isinstance(info.value, TwinError)
