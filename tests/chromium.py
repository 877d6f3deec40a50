"""A page in headless Chromium (Debian package ``chromium``), loopback only: screenshots, and
scripts run in the page (to move a slider and read what the page shows).

WebGL runs on SwiftShader (no GPU).  The page is loaded, driven and shot through the DevTools
protocol on a loopback port: Chromium's own ``--screenshot --virtual-time-budget`` hangs now and
then on a busy machine (about one shot in ten here), a real-time wait after the load event does
not.  Chromium is told to resolve no host name but 127.0.0.1 and to use no proxy, so a page that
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
from typing import Any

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


class _Session:
    """One DevTools connection and the page target it drives (async)."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.ids = itertools.count(1)
        self.events: list[dict] = []
        self.session: str | None = None

    async def call(self, method: str, **params) -> dict:
        n = next(self.ids)
        msg = {"id": n, "method": method, "params": params}
        if self.session:
            msg["sessionId"] = self.session
        await self.conn.write_message(json.dumps(msg))
        while True:
            raw = await self.conn.read_message()
            if raw is None:
                raise ConnectionError("chromium closed the DevTools connection")
            reply = json.loads(raw)
            if reply.get("id") == n:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]
            self.events.append(reply)


class Page:
    """A page opened in a fresh headless Chromium (context manager; the browser and its
    helpers are killed on exit).

    Parameters
    ----------
    url : str
        What to load; the page counts as loaded at its load event.
    window_px : (int, int)
        The viewport.
    timeout_s : float
        Bound on every wait of this page (start, load, scripts, shots).
    """

    def __init__(self, url: str, *, window_px: tuple[int, int] = WINDOW_PX,
                 timeout_s: float = 60.0) -> None:
        self.url, self.window_px, self.timeout_s = url, window_px, timeout_s
        self._stack = contextlib.ExitStack()
        self._loop = asyncio.new_event_loop()
        self._proc: subprocess.Popen | None = None

    def __enter__(self) -> Page:
        try:
            profile = self._stack.enter_context(tempfile.TemporaryDirectory(prefix="chromium-"))
            self._log = self._stack.enter_context(tempfile.TemporaryFile())
            cmd = [find_chromium(), *_FLAGS, f"--user-data-dir={profile}",
                   f"--window-size={self.window_px[0]},{self.window_px[1]}", "about:blank"]
            self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self._log,
                                          stderr=self._log, start_new_session=True)
            devtools = _devtools_url(Path(profile), self._proc,
                                     time.monotonic() + self.timeout_s)
            self._session = self._run(self._open(devtools))
        except BaseException as exc:
            self.__exit__(type(exc), exc, None)
            if isinstance(exc, (TimeoutError, ConnectionError, RuntimeError, OSError)):
                self._fail(exc)
            raise
        return self

    def __exit__(self, *exc_info) -> None:
        try:
            session = getattr(self, "_session", None)
            if session is not None:
                session.conn.close()
        finally:
            if self._proc is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self._proc.pid, signal.SIGKILL)
                self._proc.wait()
            self._loop.close()
            self._stack.close()

    def _run(self, coroutine):
        return self._loop.run_until_complete(asyncio.wait_for(coroutine, self.timeout_s))

    def _fail(self, exc: BaseException) -> None:
        self._log.seek(0)
        lines = [ln for ln in self._log.read().decode(errors="replace").splitlines()
                 if "dbus" not in ln]
        pytest.fail(f"chromium on {self.url} failed: {exc!r}\n" + "\n".join(lines[-20:]))

    async def _open(self, devtools: str) -> _Session:
        s = _Session(await websocket_connect(devtools, max_message_size=256 * 2**20))
        target = await s.call("Target.createTarget", url="about:blank")
        s.session = (await s.call("Target.attachToTarget", targetId=target["targetId"],
                                  flatten=True))["sessionId"]
        await s.call("Page.enable")
        await s.call("Network.enable")
        await s.call("Emulation.setDeviceMetricsOverride", width=self.window_px[0],
                     height=self.window_px[1], deviceScaleFactor=1, mobile=False)
        s.events.clear()
        await s.call("Page.navigate", url=self.url)
        while not any(e.get("method") == "Page.loadEventFired" for e in s.events):
            await s.call("Runtime.evaluate", expression="0")
            await asyncio.sleep(0.05)
        return s

    @property
    def requested_urls(self) -> tuple[str, ...]:
        """Every URL the page asked for so far (requests and websockets), after its own."""
        return tuple(e["params"]["request"]["url"] if e["method"] == "Network.requestWillBeSent"
                     else e["params"]["url"] for e in self._session.events if e.get("method")
                     in ("Network.requestWillBeSent", "Network.webSocketCreated"))

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (promises awaited)."""
        async def run():
            reply = await self._session.call("Runtime.evaluate", expression=expression,
                                             returnByValue=True, awaitPromise=True)
            if "exceptionDetails" in reply:
                raise RuntimeError(f"{expression!r} raised: {reply['exceptionDetails']}")
            return reply["result"].get("value")
        try:
            return self._run(run())
        except (TimeoutError, ConnectionError) as exc:
            self._fail(exc)

    def wait_for(self, expression: str, timeout_s: float | None = None) -> Any:
        """Poll ``expression`` until it is truthy; its value (fails the test on timeout)."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.05)
        pytest.fail(f"{self.url}: {expression!r} never held within {timeout_s} s")

    def settle(self, seconds: float) -> None:
        """Let the page run for ``seconds`` of real time."""
        self._run(asyncio.sleep(seconds))

    def shot(self, png: Path) -> Shot:
        """The viewport as PNG, written to ``png``."""
        try:
            data = self._run(self._session.call("Page.captureScreenshot", format="png"))
        except (TimeoutError, ConnectionError, RuntimeError) as exc:
            self._fail(exc)
        png = Path(png)
        png.write_bytes(base64.b64decode(data["data"]))
        return Shot(png, self.requested_urls)


def screenshot(url: str, png: Path, *, window_px: tuple[int, int] = WINDOW_PX,
               settle_s: float = 1.5, timeout_s: float = 60.0) -> Shot:
    """Load ``url``, wait for the load event and ``settle_s`` more, write the view to ``png``."""
    with Page(url, window_px=window_px, timeout_s=timeout_s) as page:
        page.settle(settle_s)
        return page.shot(png)
