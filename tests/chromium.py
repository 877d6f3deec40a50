"""Screenshots of a page in headless Chromium (Debian package ``chromium``), loopback only.

WebGL runs on SwiftShader (no GPU).  The page is loaded and shot through the DevTools protocol
on a loopback port: Chromium's own ``--screenshot --virtual-time-budget`` hangs now and then on
a busy machine (about one shot in ten here), a real-time wait after the load event does not.
Chromium is told to resolve no host name but 127.0.0.1 and to use no proxy, so a page that
needs the network fails to load its resources rather than reaching out; the exported replay
(file://) and the live page (http://127.0.0.1:PORT/static/) need nothing else.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from tornado.websocket import websocket_connect

CHROMIUM = "/usr/bin/chromium"
WINDOW_PX = (1024, 768)
_FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
          "--no-first-run", "--disable-background-networking", "--disable-component-update",
          "--disable-sync", "--enable-unsafe-swiftshader", "--no-proxy-server",
          "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
          "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0")


def find_chromium() -> str:
    """Path of the Chromium binary; fails the calling test when it is not installed."""
    path = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    if path is None:
        pytest.fail(f"headless Chromium is required: {CHROMIUM} not found "
                    f"(apt-get install chromium)")
    return path


def _devtools_url(profile: Path, proc: subprocess.Popen, deadline: float) -> str:
    """The browser's DevTools websocket, from the DevToolsActivePort file Chromium writes."""
    port_file = profile / "DevToolsActivePort"
    while time.monotonic() < deadline and proc.poll() is None:
        lines = port_file.read_text().split() if port_file.exists() else []
        if len(lines) == 2:
            return f"ws://127.0.0.1:{lines[0]}{lines[1]}"
        time.sleep(0.05)
    raise TimeoutError("chromium did not open its DevTools port")


@dataclass(frozen=True)
class Shot:
    """A screenshot and every URL the page asked for (requests and websockets)."""

    png: Path
    requested_urls: tuple[str, ...]


async def _shoot(devtools: str, url: str, window_px: tuple[int, int],
                 settle_s: float) -> tuple[bytes, list[str]]:
    """Open ``url`` in a new page, wait for its load event plus ``settle_s``, capture PNG.

    Returns the PNG bytes and the URLs the page requested (after ``url`` itself).
    """
    conn = await websocket_connect(devtools, max_message_size=256 * 2**20)
    ids = itertools.count(1)
    events: list[dict] = []

    async def call(method: str, session: str | None = None, **params) -> dict:
        n = next(ids)
        msg = {"id": n, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        await conn.write_message(json.dumps(msg))
        while True:
            raw = await conn.read_message()
            if raw is None:
                raise ConnectionError("chromium closed the DevTools connection")
            reply = json.loads(raw)
            if reply.get("id") == n:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            events.append(reply)

    try:
        target = await call("Target.createTarget", url="about:blank")
        session = (await call("Target.attachToTarget", targetId=target["targetId"],
                              flatten=True))["sessionId"]
        await call("Page.enable", session)
        await call("Network.enable", session)
        await call("Emulation.setDeviceMetricsOverride", session, width=window_px[0],
                   height=window_px[1], deviceScaleFactor=1, mobile=False)
        events.clear()
        await call("Page.navigate", session, url=url)
        while not any(e.get("method") == "Page.loadEventFired" for e in events):
            await call("Runtime.evaluate", session, expression="0")
            await asyncio.sleep(0.05)
        await asyncio.sleep(settle_s)
        shot = await call("Page.captureScreenshot", session, format="png")
        requested = [e["params"]["request"]["url"] if e["method"] == "Network.requestWillBeSent"
                     else e["params"]["url"] for e in events if e.get("method") in
                     ("Network.requestWillBeSent", "Network.webSocketCreated")]
        return base64.b64decode(shot["data"]), requested
    finally:
        conn.close()


def screenshot(url: str, png: Path, *, window_px: tuple[int, int] = WINDOW_PX,
               settle_s: float = 1.5, timeout_s: float = 60.0) -> Shot:
    """Load ``url``, wait for the load event and ``settle_s`` more, write the view to ``png``.

    Chromium runs in a process group of its own, killed when the shot is done (its helpers
    may outlive the browser process and hold inherited pipes open, hence a log file).
    """
    png = Path(png)
    deadline = time.monotonic() + timeout_s
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile, \
            tempfile.TemporaryFile() as log:
        cmd = [find_chromium(), *_FLAGS, f"--user-data-dir={profile}",
               f"--window-size={window_px[0]},{window_px[1]}", "about:blank"]
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                                start_new_session=True)
        try:
            devtools = _devtools_url(Path(profile), proc, deadline)
            data, requested = asyncio.run(asyncio.wait_for(
                _shoot(devtools, url, window_px, settle_s), deadline - time.monotonic()))
        except (TimeoutError, ConnectionError, RuntimeError, OSError) as exc:
            log.seek(0)
            lines = [ln for ln in log.read().decode(errors="replace").splitlines()
                     if "dbus" not in ln]
            pytest.fail(f"chromium screenshot of {url} failed: {exc!r}\n"
                        + "\n".join(lines[-20:]))
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    png.write_bytes(data)
    return Shot(png, tuple(requested))
