"""The side process of the real-time loop: every message in order, never a blocked sender,
droppable messages dropped while the child is behind, and the child's work finished when its
parent closes the pipe or the spool -- or dies: a spool's child then finishes everything the
parent had written, and the parent's close waits for a child as long as it makes progress."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from twin.lockstep import spool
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


# --- the spool: nothing waits in the parent, nothing is lost with it ---------------------------

def count_slowly(messages, path: str, pause_s: float) -> int:
    """Write every message to ``path`` as it comes, ``pause_s`` after each; how many."""
    n = 0
    with open(path, "w", encoding="utf-8") as f:
        for message in messages:
            f.write(json.dumps(message) + "\n")
            f.flush()
            n += 1
            time.sleep(pause_s)
    return n


def test_a_spool_child_gets_every_message_in_order_across_segments(tmp_path, monkeypatch):
    """Segments roll (a small segment size here), each is deleted once read, the spool folder
    at the end; the target's return value comes back."""
    monkeypatch.setattr(spool, "SEGMENT_BYTES", 4096)
    out, folder = tmp_path / "out.jsonl", tmp_path / "feed.spool"
    sent = [[k, "x" * 100] for k in range(500)]            # ~55 kB: over a dozen segments
    with SideProcess(count_slowly, str(out), 0.0, name="counter", spool=folder,
                     batch_s=0.01) as side:
        side.wait_ready(60.0)
        for message in sent:
            side.send(message)
    assert side.result == len(sent)
    assert [json.loads(line) for line in out.read_text().splitlines()] == sent
    assert not folder.exists()


def test_close_waits_for_a_slow_child_and_reports_its_progress(tmp_path):
    """A child 20x slower than the sender: the close waits (never kills a child that makes
    progress), calling back about once a second with the share read so far."""
    out, folder = tmp_path / "out.jsonl", tmp_path / "feed.spool"
    reports = []
    side = SideProcess(count_slowly, str(out), 0.01, name="slow", spool=folder)
    side.wait_ready(60.0)
    for k in range(300):                                     # ~3 s of the child's work
        side.send([k])
    assert side.close(progress=lambda fraction, elapsed_s: reports.append(
        (fraction, elapsed_s))) == 0
    assert side.result == 300 and side.failure == ""
    assert len(out.read_text().splitlines()) == 300
    assert reports, "a close over a second long says how far it is"
    assert [f for f, _ in reports] == sorted(f for f, _ in reports)
    assert all(0.0 <= f <= 1.0 for f, _ in reports) and reports[0][1] >= 1.0


def stall(messages) -> None:
    """Take one message, then never another (a child that hangs)."""
    next(iter(messages))
    time.sleep(3600)


def test_a_child_that_makes_no_progress_is_killed_and_said_so(tmp_path):
    side = SideProcess(stall, name="stuck", spool=tmp_path / "feed.spool")
    side.wait_ready(60.0)
    side.send(["first"])
    side.send(["x" * 200_000])                  # more than it reads before it hangs
    status = side.close(stall_s=1.0)
    assert status is not None and status < 0            # killed
    assert "made no progress for 1 s: killed" in side.failure
    assert side.result is None


SENDER = """
import sys, time
from pathlib import Path
from twin.lockstep.side_process import SideProcess
from test_side_process import count_slowly

if __name__ == "__main__":
    out, folder = sys.argv[1], Path(sys.argv[2])
    side = SideProcess(count_slowly, out, 0.002, name="slow", spool=folder, batch_s=0.05)
    side.wait_ready(60.0)
    print(side.pid, flush=True)
    k = 0
    while True:
        side.send([k])
        print(k, flush=True)
        k += 1
        time.sleep(0.002)
"""


def test_a_sender_killed_by_sigkill_loses_only_its_last_batch(tmp_path):
    """The child is slower than the sender (it is behind by seconds when the sender dies), yet
    everything the sender had written to the spool ends in the child's file: what a SIGKILL
    loses is the batch still in the sender (at most 50 ms of messages), not what the child had
    not read yet."""
    out, folder = tmp_path / "out.jsonl", tmp_path / "feed.spool"
    script = tmp_path / "sender.py"
    script.write_text(SENDER)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent),
                                                        str(Path(__file__).parents[1])])}
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(folder)],
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        child = int(proc.stdout.readline())
        last = -1
        for line in proc.stdout:
            last = int(line)
            if last >= 1000:
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
    gone, alive = psutil.wait_procs([psutil.Process(child)], timeout=120)
    assert alive == [], "the child finishes what the spool holds, then ends"
    received = [json.loads(line)[0] for line in out.read_text().splitlines()]
    assert received == list(range(len(received)))           # in order, none skipped
    assert len(received) >= 1000 - 0.05 / 0.002 - 1           # at most the last batch lost
    assert not folder.exists()


def test_the_spool_reader_follows_ends_and_leaves_out_a_torn_tail(tmp_path):
    folder = tmp_path / "s"
    writer = spool.SpoolWriter(folder)
    writer.write(spool.record(b"one") + spool.record(b"two"))
    alive = iter([True, False])
    writer.write(spool.record(b"three")[:-2])                # the writer died mid-record
    assert list(spool.follow(folder, lambda wait_s: next(alive), poll_s=0.0)) == [
        b"one", b"two"]
    assert not folder.exists()
    folder2 = tmp_path / "t"
    writer = spool.SpoolWriter(folder2)
    writer.write(spool.record(b"a"))
    writer.close()
    assert list(spool.follow(folder2, lambda wait_s: True)) == [b"a"]    # the end record
    with pytest.raises(ValueError, match="must not be empty"):
        spool.record(b"")


def fail_after_the_first(messages) -> None:
    next(iter(messages))
    raise RuntimeError("the child failed at work")


def test_a_spool_whose_child_died_is_written_no_more_and_says_why(tmp_path):
    side = SideProcess(fail_after_the_first, name="failing", spool=tmp_path / "feed.spool")
    side.wait_ready(60.0)
    deadline = time.monotonic() + 60.0
    while not side.failure and time.monotonic() < deadline:
        side.post(["x" * 1000])            # written to the spool until the death is seen
        time.sleep(0.01)
    assert "failing ended with status 1 before its spool did" in side.failure
    written = side.sent_bytes
    side.post(["ignored"])
    assert side.sent_bytes == written
    assert side.close() == 1 and side.result is None
