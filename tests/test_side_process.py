"""The side process of the real-time loop: every message in order, never a blocked sender,
droppable messages dropped while the child is behind, and the child's work finished when its
parent closes the pipe."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from twin.lockstep.side_process import PIPE_BYTES, SideProcess, SideProcessError


def collect(messages, path: str, gate: str) -> None:
    """Wait for the file ``gate`` (while the parent fills the pipe), then write every message."""
    while not os.path.exists(gate):
        time.sleep(0.01)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(list(messages), f)


def test_every_message_arrives_in_order_and_the_sender_never_waits(tmp_path):
    out, gate = tmp_path / "out.json", tmp_path / "gate"
    with SideProcess(collect, str(out), str(gate), name="collector") as side:
        # the child reads nothing until the gate opens: ~6 MB must wait in the parent's backlog,
        # beyond the pipe, without a send blocking (a blocked send would hang this test)
        sent = [[k, "x" * 1000] for k in range(6000)]
        for message in sent:
            side.send(message)
        assert side.backlog_bytes > PIPE_BYTES
        side.send(["view", 0], droppable=True)       # a backlog waits: dropped, counted
        assert side.dropped == 1
        Path(gate).touch()
    assert json.loads(out.read_text()) == sent


def fail(messages) -> None:
    raise RuntimeError("the child failed")


def test_a_failed_child_makes_send_raise_the_error_its_callers_record(tmp_path):
    side = SideProcess(fail, name="failing")
    deadline = time.monotonic() + 30.0
    with pytest.raises(SideProcessError, match="failing is gone"):
        while time.monotonic() < deadline:
            side.send(["x" * 60000])                  # fills the pipe, then meets its end
            time.sleep(0.01)
    assert side.close() == 1


def test_a_child_is_ready_when_its_target_reads_and_one_that_fails_first_says_so(tmp_path):
    out, gate = tmp_path / "out.json", tmp_path / "gate"
    gate.touch()
    with SideProcess(collect, str(out), str(gate), name="collector") as side:
        side.wait_ready(60.0)
        side.send(["after ready"])
    assert json.loads(out.read_text()) == [["after ready"]]
    failing = SideProcess(fail, name="failing")
    with pytest.raises(SideProcessError, match="failing ended before it was ready"):
        failing.wait_ready(60.0)
    assert failing.close() == 1


def test_a_loop_that_goes_on_without_its_child_gets_the_failure_recorded_not_raised():
    side = SideProcess(fail, name="failing")
    side.expect_ready(60.0)
    assert "failing ended before it was ready" in side.failure
    side.post(["ignored"])                             # recorded already: not raised
    assert side.close() == 1 and "failing ended" in side.failure
