"""What opening a protocol-v2 session costs, beside the one round trip version 1 took.

Both ends in this process on real UDP sockets of 127.0.0.1, one after the other (no threads, no
scheduler between them): the host's :class:`~hil.link.RigLink` and the rig's
:class:`~hil.emulator_intake.CommandIntake` (the emulator's own receiving side).  Side by side in
each pass, with and without a key:

- **v2 opening**: ``begin_session`` + hello → challenge → answer → the session's first frame read
  by the host (3 datagrams before the frame, an HKDF on each end, 4 MACs on a keyed link);
- **one round trip**: a hello sent, read by the rig, a frame sent back and read by the host —
  what version 1's opening was (its hello was answered by the first frame).

The ratio of the medians is the figure; the absolute times are this machine's under its load at
the time.  Neither includes the network (tens of µs on a direct link each way) nor the rig's
own wait for its next tick (up to T = 2 ms), which both versions pay; the reset's budget is 2 s.

Run: ``.venv/bin/python benchmarks/handshake.py [--passes N] [--openings N] [--json]``
"""

from __future__ import annotations

import argparse
import json
import select
import socket
import statistics
import time

from hil.emulator_intake import CommandIntake
from hil.endpoints import AuthKey
from hil.link import RigLink
from hil.protocol import Frame, FrameStatus, encode

KEY = AuthKey(bytes(range(32)))


class LoopbackRig:
    """A rig socket with the emulator's receiving side, stepped by hand."""

    def __init__(self, key: AuthKey | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.url = f"udp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.intake = CommandIntake(key, send=lambda data, to: self.sock.sendto(data, to) > 0)
        self.k = 0

    def read_one(self) -> None:
        data, sender = self.sock.recvfrom(256)
        self.intake.take(data, sender, time.perf_counter_ns())

    def send_frame(self, to: tuple) -> None:
        frame = Frame(self.k, time.monotonic_ns(), 5, 0, 0, 0, 0, 0, FrameStatus.EMULATOR,
                      session=self.intake.session or 0)
        self.sock.sendto(encode(frame, self.intake.frame_key), to)
        self.k += 1

    def close(self) -> None:
        self.sock.close()


def v2_opening_s(rig: LoopbackRig, link: RigLink) -> float:
    """One session opened: hello, challenge, answer, first frame (s)."""
    start = time.perf_counter()
    link.begin_session()
    link.send_hello()
    rig.read_one()                                 # hello -> challenge sent
    select.select((link._sock,), (), (), 1.0)
    assert link.receive(0.0) is None               # challenge read, answer sent
    rig.read_one()                                 # answer -> the session opens
    rig.send_frame(rig.intake.peer.sockaddr)
    frame = link.receive(1.0)
    elapsed = time.perf_counter() - start
    assert frame is not None and link.established
    return elapsed


def round_trip_s(rig: LoopbackRig, link: RigLink) -> float:
    """A hello out and a frame of the open session back (s): version 1's opening."""
    start = time.perf_counter()
    link.send_hello()
    rig.sock.recvfrom(256)
    rig.send_frame(link.local.sockaddr)
    frame = link.receive(1.0)
    elapsed = time.perf_counter() - start
    assert frame is not None
    return elapsed


def measure(key: AuthKey | None, n_openings: int) -> dict:
    rig = LoopbackRig(key)
    try:
        with RigLink(rig.url, key=key) as link:
            v2_opening_s(rig, link)                # warm: imports, first allocations
            v2, v1 = [], []
            for _ in range(n_openings):
                v2.append(v2_opening_s(rig, link))
                v1.append(round_trip_s(rig, link))
    finally:
        rig.close()
    return {"v2_opening_us": statistics.median(v2) * 1e6,
            "round_trip_us": statistics.median(v1) * 1e6}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--passes", type=int, default=5)
    parser.add_argument("--openings", type=int, default=200)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results = {}
    for name, key in (("unkeyed", None), ("keyed", KEY)):
        passes = [measure(key, args.openings) for _ in range(args.passes)]
        v2 = [p["v2_opening_us"] for p in passes]
        v1 = [p["round_trip_us"] for p in passes]
        results[name] = {"v2_opening_us": v2, "round_trip_us": v1,
                         "ratio": [a / b for a, b in zip(v2, v1)]}
    if args.json:
        print(json.dumps(results))
        return
    for name, r in results.items():
        print(f"{name}: v2 opening median {statistics.median(r['v2_opening_us']):.0f} us, one "
              f"round trip {statistics.median(r['round_trip_us']):.0f} us, ratio "
              f"{min(r['ratio']):.2f}-{max(r['ratio']):.2f} over {args.passes} passes of "
              f"{args.openings} openings")


if __name__ == "__main__":
    main()
