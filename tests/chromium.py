"""Drive a real headless Chromium over the DevTools protocol (``--remote-debugging-pipe``).

No Python dependency: the protocol runs over two pipes (Chromium reads commands on fd 3 and
writes replies and events on fd 4, NUL-separated JSON). :func:`load_page` opens a file, waits
for its load event and returns the console errors, uncaught exceptions, failed loads (``Log``
entries of level error), the state of every ``<img>`` and a full-page screenshot.
"""

from __future__ import annotations

import base64
import json
import os
import select
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run", "--no-default-browser-check",
    "--remote-debugging-pipe",
)


@dataclass
class PageLoad:
    """What Chromium saw while loading one page."""

    errors: list[str] = field(default_factory=list)   # console.error, exceptions, failed loads
    console: list[str] = field(default_factory=list)  # every console message (type: text)
    images: list[dict[str, Any]] = field(default_factory=list)  # alt, complete, naturalWidth
    screenshot: bytes = b""
    title: str = ""


class _Pipe:
    def __init__(self, chromium: str, user_data_dir: str, timeout: float) -> None:
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()

        def fds() -> None:  # in the child: its fd 3 reads our commands, fd 4 carries its replies
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)  # never dup2(fd, fd): keeps CLOEXEC
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [chromium, *FLAGS, f"--user-data-dir={user_data_dir}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            preexec_fn=fds, close_fds=False,
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self.deadline = time.monotonic() + timeout
        self._buf = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []

    def _read_message(self) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = self.deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium did not answer in time")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the pipe (exit {self.proc.poll()})")
                self._buf += chunk
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> Any:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            reply = self._read_message()
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str) -> dict[str, Any]:
        for i, e in enumerate(self.events):
            if e.get("method") == method:
                return self.events.pop(i)
        while True:
            e = self._read_message()
            if e.get("method") == method:
                return e
            self.events.append(e)

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._r, self._w):
            try:
                os.close(fd)
            except OSError:
                pass


def load_page(chromium: str, path: Path, width: int = 1280, timeout: float = 120.0) -> PageLoad:
    """Open ``path`` in a fresh headless Chromium profile and report what happened."""
    with tempfile.TemporaryDirectory(prefix="hmhs-chromium-") as profile:
        pipe = _Pipe(chromium, profile, timeout)
        try:
            target = pipe.send("Target.createTarget", {"url": "about:blank"})["targetId"]
            session = pipe.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for domain in ("Runtime", "Log", "Page"):
                pipe.send(f"{domain}.enable", session=session)
            pipe.send("Emulation.setDeviceMetricsOverride",
                      {"width": width, "height": 900, "deviceScaleFactor": 1, "mobile": False},
                      session=session)
            pipe.send("Page.navigate", {"url": Path(path).resolve().as_uri()}, session=session)
            pipe.wait_event("Page.loadEventFired")
            res = PageLoad()
            res.images = json.loads(pipe.send("Runtime.evaluate", {
                "expression": "JSON.stringify([...document.images].map(i => ({alt: i.alt, complete: "
                              "i.complete, naturalWidth: i.naturalWidth})))",
                "returnByValue": True}, session=session)["result"]["value"])
            res.title = pipe.send("Runtime.evaluate", {"expression": "document.title", "returnByValue": True},
                                  session=session)["result"]["value"]
            shot = pipe.send("Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True},
                             session=session)
            res.screenshot = base64.b64decode(shot["data"])
            for e in pipe.events:
                m, p = e.get("method"), e.get("params", {})
                if m == "Runtime.consoleAPICalled":
                    text = " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
                    res.console.append(f"{p.get('type')}: {text}")
                    if p.get("type") in ("error", "assert"):
                        res.errors.append(f"console.{p.get('type')}: {text}")
                elif m == "Runtime.exceptionThrown":
                    res.errors.append("exception: " + json.dumps(p.get("exceptionDetails", {}))[:500])
                elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                    ent = p["entry"]
                    res.errors.append(f"log: {ent.get('text')} {ent.get('url', '')}")
            return res
        finally:
            pipe.close()
