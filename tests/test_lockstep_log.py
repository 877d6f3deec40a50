"""The lockstep run's log (``twin.logs.process.LockstepLog``), fed in-process frames of the
emulated rig: every frame it is given ends in ``run.mcap`` in order, with the host's wall clock,
on one time axis; the account it gives is the one the file holds; a log that could not be
written says so and counts every frame as lost; what happened to the run is on
``/twin/events`` beside the monitor's events."""

from __future__ import annotations

import time
from types import SimpleNamespace

import jsonschema
import pytest

from controller.scheme import TorqueTerms
from hil.protocol import Frame, FrameStatus
from rig_frames import CONFIG, record
from twin.lockstep.events import Event
from twin.lockstep.rig_run import FrameRecord, LockstepWatch
from twin.logs.account import ACCOUNT_METADATA, FrameAccount
from twin.logs.process import LockstepLog
from twin.logs.reader import read_log
from twin.logs.replay import logged_events

T_NS = round(CONFIG.sampling_time_s * 1e9)
TERMS = TorqueTerms(*[0.0] * len(TorqueTerms._fields))


@pytest.fixture(scope="module")
def frame_records() -> list[FrameRecord]:
    """1.5 s of the emulated rig's frames as ``run_lockstep`` hands them to its sink: the
    first (the reset's) without a command, then every third passed over (no command)."""
    frames = record(1.5)
    watch = LockstepWatch(CONFIG)
    wall0 = time.time_ns()
    out = []
    for k, f in enumerate(frames):
        tick = (watch.start(f.sensed, f.applied_torque_nm) if k == 0 else
                watch.frame(f.sensed, f.applied_torque_nm, f.drive_enabled, f.t_s)[0])
        command = (None if k == 0 or k % 3 == 0 else
                   SimpleNamespace(terms=TERMS, dac_code=k % 2048, torque_nm=0.001 * k))
        out.append(FrameRecord(k * T_NS / 1e9, 0.0, Frame(
            k, 5 * 10**9 + k * T_NS, k, 0, 0, 0, 0, 0, FrameStatus.EMULATOR), f.sensed,
            f.applied_torque_nm, tick, command, watch.twin, wall0 + k * T_NS + 40_000))
    return out


def test_every_frame_given_is_logged_in_order_and_the_account_is_the_files(tmp_path,
                                                                          frame_records):
    path = tmp_path / "run.mcap"
    with LockstepLog(path, CONFIG) as log:
        for rec in frame_records:
            log.lockstep_frame(rec)
        account = log.close()
    n = len(frame_records)
    assert account == FrameAccount(n, n) and account.complete
    assert not path.with_suffix(".spool").exists()            # the spool is gone once read
    run = read_log(path)
    assert not run.truncated
    frames = [m.data for m in run.on("/rig/measurement")]
    assert [f["seq"] for f in frames] == list(range(n))
    assert FrameAccount.from_metadata(run.metadata[ACCOUNT_METADATA]) == account
    assert len(run.on("/twin/prediction")) == len(run.on("/twin/residual")) == n
    assert len(run.on("/controller/command")) == sum(r.command is not None
                                                     for r in frame_records)
    # one time axis: the log's t = 0 is the host's wall clock at the first frame, and every
    # message is stamped with its frame's rig time on it; the host's wall clock rides along
    start_ns = int(run.metadata["run"]["start_ns"])
    assert start_ns == frame_records[0].host_ns
    for m, rec in zip(run.on("/rig/measurement"), frame_records):
        assert m.log_time_ns == start_ns + round(rec.t_s * 1e9)
        assert m.data["host_time_ns"] == rec.host_ns and m.data["t_s"] == rec.t_s
    validator = jsonschema.Draft202012Validator(run.schemas["/rig/measurement"][1])
    validator.validate(frames[0])


def test_what_happened_is_on_twin_events_beside_the_monitors_events(tmp_path, frame_records):
    path = tmp_path / "run.mcap"
    with LockstepLog(path, CONFIG) as log:
        for rec in frame_records[:200]:
            log.lockstep_frame(rec)
        log.event(Event(0.25, "C3", "spike", 0.02, "sensor", "C3", {"offset": 0.02}, "a jump"))
        log.note(0.3, "rig-silent (host t = 0.310 s): no valid frame", source="rig link")
        log.close()
    run = read_log(path)
    events, notes = logged_events(run)
    assert [(e["t"], e["channel"], e["cause"]) for e in events] == [(0.25, "C3", "sensor")]
    assert notes == [{"t": 0.3, "source": "rig link",
                      "message": "rig-silent (host t = 0.310 s): no valid frame"}]
    assert {m.data["level"] for m in run.on("/twin/events")} == {3}       # foxglove WARNING
    validator = jsonschema.Draft202012Validator(run.schemas["/twin/events"][1])
    for m in run.on("/twin/events"):
        validator.validate(m.data)


def test_a_log_that_cannot_be_written_counts_every_frame_as_lost(tmp_path, frame_records):
    path = tmp_path / "run.mcap"
    path.mkdir()                                 # a folder where the file should be
    log = LockstepLog(path, CONFIG)
    for rec in frame_records[:100]:
        log.lockstep_frame(rec)
    account = log.close()
    assert account == FrameAccount(100, 0, {"log-process": 100}) and not account.complete
    assert "run-log" in log.failure and not path.with_suffix(".spool").exists()
    assert "lost 100 (100 log-process)" in account.text
