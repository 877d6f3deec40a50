"""The keyed rig link between real processes on 127.0.0.1: replay, second hosts, key files,
the emulator's receive buffer (docs/protocol.md, sections 5, 6, 10 and 11).

The attacker here is a socket on another port of 127.0.0.1 that replays, byte for byte, every
datagram the real host sent (recorded by a tap on the host's socket): its hellos, its answer, its
commands or keepalives.  Every expected count is the one the tables of section 4 give.
"""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from hil.adapter import RigAdapter, RigBusyError
from hil.emulated_rig import EmulatedRig
from hil.emulator import RigEmulator
from hil.endpoints import load_key
from hil.link import RECEIVE_BUFFER_BYTES, RigLink
from hil.protocol import FrameStatus
from hil.rig_profile import load_rig_profile
from test_emulator import (CONFIGURATION, HOLD_NM, SIGNALS, START_TIMEOUT_S, T, RecordingLink,
                           adds_up, emulator, finish)

PAUSES_S = (0.1, 0.6, 5.0)      # the host quiet: within the peer timeout, past it, long past it
TYPES = {3: "hello", 5: "answer", 2: "command"}


class Tap:
    """A host socket that keeps a copy of every datagram sent through it (the wire, recorded)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock, self.sent = sock, []

    def sendto(self, data, address):
        self.sent.append(bytes(data))
        return self._sock.sendto(data, address)

    def __getattr__(self, name):
        return getattr(self._sock, name)


def key_file(tmp_path, content=bytes(range(32))):
    path = tmp_path / "rig.key"
    path.write_bytes(content)
    path.chmod(0o600)
    return path


def run_host(adapter: RigAdapter, n_ticks: int) -> list:
    """``n_ticks`` of the host's loop (holding torque in control mode); the fresh frames."""
    frames = []
    for _ in range(n_ticks):
        adapter.advance(HOLD_NM, T)
        if adapter.frame_is_fresh:
            frames.append(adapter.frame)
    return frames


@pytest.mark.parametrize("mode", ["control", pytest.param("observe", marks=pytest.mark.slow)])
def test_a_replayed_keyed_session_changes_nothing(mode, tmp_path):
    path = key_file(tmp_path)
    key = load_key(path)
    with emulator("--mode", mode, "--key-file", str(path), "--duration", "60") as (proc, url), \
            RecordingLink(url, key=key) as link, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        attacker.bind(("127.0.0.1", 0))
        tap = link._sock = Tap(link._sock)
        adapter = RigAdapter(link, SIGNALS, mode=mode, silence_s=1.0)
        adapter.reset(0.0)
        frames = [adapter.frame, *run_host(adapter, 100)]
        recorded, events, counters = list(tap.sent), adapter.events, link.counters
        for pause_s in PAUSES_S:
            time.sleep(pause_s)                    # the host quiet, as in the v1 hijack
            for data in recorded:
                attacker.sendto(data, link.rig.sockaddr)
            frames += run_host(adapter, 100)       # the host, back: its session goes on
            assert adapter.frame_is_fresh and frames[-1].sequence > frames[0].sequence
        # a second host with the key, while the first lives: refused, and told so
        with RigLink(url, key=key) as second:
            with pytest.raises(RigBusyError, match=r"^rig busy: udp://127\.0\.0\.1:\d+ refused"):
                RigAdapter(second, SIGNALS, mode=mode, reset_timeout_s=0.25).reset(0.0)
            second_hellos = second.counters.hellos
        run_host(adapter, 10)
        host_url, port = link.local.url, link.rig.port
        summary, _ = finish(proc, signum=signal.SIGINT)
    kinds = [TYPES[d[3]] for d in recorded]
    n = {kind: kinds.count(kind) for kind in TYPES.values()}
    # the host's datagrams: its hellos until the challenge came, its answer, its commands (one
    # per frame) or keepalives (one per 0.1 s)
    assert n["answer"] == 1 and n["hello"] >= 1, (n, events, counters)
    assert n["command"] >= (50 if mode == "control" else 1), (n, events, counters)
    commands, rejected = summary["commands"], summary["commands"]["rejected"]
    # one session, the host's; every replayed datagram refused, by the reason section 4 gives
    assert [(s["peer"], s["restart"]) for s in summary["sessions"]] == [(host_url, False)]
    assert rejected["source"] == len(PAUSES_S) * n["command"]       # commands from elsewhere
    assert rejected["session"] == len(PAUSES_S) * n["answer"]       # no challenge for them
    assert rejected["busy"] == n["hello"] + second_hellos           # within the peer timeout
    assert commands["challenges"] == 3 * n["hello"]                 # the host's; then past it
    assert sum(rejected.values()) == rejected["source"] + rejected["session"] + rejected["busy"]
    assert adds_up(commands, summary["sessions"])
    # whatever the rig applied came from the host's own commands, after each pause too
    sent = {c.sequence: c.dac_code for c in link.commands}
    applied = [f for f in frames if FrameStatus.COMMAND_APPLIED in f.status]
    if mode == "control":
        assert applied and all(sent[f.command_sequence] == f.dac_code for f in applied)
        assert applied[-1].sequence > frames[-50].sequence
        assert commands["accepted"] == len(link.commands)
    else:
        assert not applied and link.counters.sent == 0 and link.counters.keepalives > 0
    # a restarted rig on the same port: the recording opens nothing there either
    with emulator("--mode", mode, "--key-file", str(path), "--port", str(port)) as (proc, url), \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
        hellos = [d for d in recorded if d[3] == 3]
        for data in [d for d in recorded if d[3] != 3] + hellos:   # the hellos last: their
            attacker.sendto(data, ("127.0.0.1", port))            # challenges say all was read
        attacker.settimeout(START_TIMEOUT_S)
        replies = [attacker.recv(256) for _ in hellos]
        restarted, _ = finish(proc, signum=signal.SIGINT)
    assert [r[3] for r in replies] == [4] * len(hellos)
    assert restarted["sessions"] == [] and restarted["ticks"] == 0
    assert restarted["commands"]["challenges"] == n["hello"]
    assert restarted["commands"]["rejected"]["session"] == n["answer"]
    assert restarted["commands"]["rejected"]["source"] == n["command"]
    assert restarted["commands"]["accepted"] == 0


ENGINE_MODULES = {"numba", "exudyn", "scipy", "mcap", "foxglove", "meshcat"}


@pytest.mark.parametrize("command", ["rig-emulator", "run"])
def test_a_fifo_key_file_is_refused_at_once(command, tmp_path):
    """``twin run`` and ``twin rig-emulator`` with a FIFO as --key-file: exit 2 and the reason,
    nothing started (the timeout only guards against the hang of issue 20).

    "At once" (issue 20: < 1 s) is asserted as the fact that makes it hold on any machine: the
    refusal comes before any engine is imported (numba, Exudyn and scipy cost 2.9-3.5 s of CPU
    before the command line imported them lazily), read from the child's ``-X importtime``."""
    fifo = tmp_path / "rig.key"
    os.mkfifo(fifo, 0o600)
    argv = [sys.executable, "-X", "importtime", "-m", "twin.cli", command, "--key-file",
            str(fifo), "--duration", "1"]
    child = subprocess.run(argv, capture_output=True, text=True, timeout=START_TIMEOUT_S)
    assert child.returncode == 2, child.stderr
    assert f"--key-file {fifo}: expected a regular file, got a FIFO (named pipe)" in child.stderr
    assert "Traceback" not in child.stderr and "ready" not in child.stdout
    imported = {line.rsplit("|", 1)[1].strip() for line in child.stderr.splitlines()
                if line.startswith("import time:")}
    assert "twin.cli" in imported and imported.isdisjoint(ENGINE_MODULES), \
        sorted(imported & ENGINE_MODULES)


def test_the_emulator_asks_the_hosts_receive_buffer_and_holds_a_burst_of_500():
    """Issue 20: with the default buffer a burst of 500 commands lost 157 in the kernel.  (The
    burst fits in the 2 MiB Linux grants for 1 MiB asked, when net.core.rmem_max allows it: 4 MiB
    on this machine kind.)"""
    rig = EmulatedRig(CONFIGURATION.linkage, load_rig_profile(), SIGNALS)
    with RigEmulator(rig) as emu, RigLink(emu.local.url) as link, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as burst:
        granted = emu._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert granted == link._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        with open("/proc/sys/net/core/rmem_max") as f:
            rmem_max = int(f.read())
        assert granted == 2 * min(RECEIVE_BUFFER_BYTES, rmem_max)   # Linux doubles what it grants
        datagram = bytes(66)                       # an authenticated command's length
        for _ in range(500):
            burst.sendto(datagram, emu.local.sockaddr)
        n = 0
        emu._sock.setblocking(False)
        while True:
            try:
                emu._sock.recv(256)
            except BlockingIOError:
                break
            n += 1
    assert n == 500
