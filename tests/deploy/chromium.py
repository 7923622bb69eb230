"""Headless Chromium over the DevTools protocol, on a pipe (no websocket, no dependency).

``--remote-debugging-pipe`` makes Chromium read DevTools commands from fd 3
and write replies to fd 4, NUL-separated JSON.  That is enough to open a page,
let it render for as long as needed (the Rerun web viewer is WebAssembly that
streams data in over gRPC-web), and take screenshots; ``--screenshot`` alone
cannot wait for either.
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--no-default-browser-check", "--disable-default-apps",
    "--disable-extensions", "--mute-audio", "--hide-scrollbars",
    # a headless page counts as hidden: keep its timers and frames running
    "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
)


def find_chromium() -> str | None:
    """``$MAS_CHROMIUM``, else ``chromium`` / ``chromium-browser`` / ``google-chrome`` on PATH."""
    env = os.environ.get("MAS_CHROMIUM")
    if env:
        return env
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


class Chromium:
    """One headless browser with one page.  Use as a context manager.

    Parameters
    ----------
    exe : str
        The browser executable.
    width, height : int
        Viewport size in CSS pixels (device scale factor 1).
    log : Path, optional
        Where the browser's stderr goes.
    """

    def __init__(self, exe: str, width: int = 1280, height: int = 800,
                 log: Path | None = None) -> None:
        self.width, self.height = width, height
        self._udd = tempfile.mkdtemp(prefix="mas-chromium-")
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()

        def child() -> None:  # runs in the child between fork and exec
            # via fds >= 10 first, so that neither end is clobbered by the other
            r = fcntl.fcntl(to_chrome_r, fcntl.F_DUPFD, 10)
            w = fcntl.fcntl(from_chrome_w, fcntl.F_DUPFD, 10)
            os.dup2(r, 3)
            os.dup2(w, 4)
            os.setpgrp()  # its own process group: killed as a whole

        err = open(log, "w") if log else subprocess.DEVNULL
        self.proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={self._udd}",
             f"--window-size={width},{height}", "--remote-debugging-pipe", "about:blank"],
            pass_fds=(3, 4), preexec_fn=child, stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=err,
        )
        if log:
            err.close()
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._id = 0
        self.session: str | None = None

    # -- protocol --------------------------------------------------------
    def send(self, method: str, params: dict | None = None, *, session: str | None = None,
             timeout: float = 30.0) -> dict:
        """Send one command and wait for its reply (events in between are dropped)."""
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        end = time.monotonic() + timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{method}: no reply from the browser in {timeout} s")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    raise EOFError(f"{method}: the browser closed the pipe "
                                   f"(exit code {self.proc.poll()})")
                self._buf += chunk

    def open(self, url: str) -> None:
        """Open ``url`` in a fresh page with the configured viewport."""
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.send("Target.attachToTarget",
                                 {"targetId": target, "flatten": True})["sessionId"]
        self.send("Emulation.setDeviceMetricsOverride",
                  {"width": self.width, "height": self.height, "deviceScaleFactor": 1,
                   "mobile": False}, session=self.session)
        self.send("Page.enable", session=self.session)
        self.send("Page.navigate", {"url": url}, session=self.session)

    def screenshot(self) -> bytes:
        """The page as PNG bytes."""
        data = self.send("Page.captureScreenshot", {"format": "png"}, session=self.session,
                         timeout=120.0)["data"]
        return base64.b64decode(data)

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                self.send("Browser.close", timeout=5.0)
                self.proc.wait(5.0)
        except Exception:
            pass
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, 9)
            except ProcessLookupError:
                pass
            self.proc.wait()
        else:  # renderer/GPU helpers of a browser that exited
            try:
                os.killpg(self.proc.pid, 9)
            except ProcessLookupError:
                pass
        for fd in (self._w, self._r):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(self._udd, ignore_errors=True)

    def __enter__(self) -> "Chromium":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- image measures ----------------------------------------------------------


def decode_png(png: bytes) -> np.ndarray:
    """PNG bytes -> (h, w, 3) uint8 array (Pillow, which matplotlib depends on)."""
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        return np.asarray(im.convert("RGB"))


def colored_fraction(img: np.ndarray, box: tuple[int, int, int, int]) -> float:
    """Fraction of strongly coloured pixels in ``box = (x0, y0, x1, y1)``.

    Rerun's chrome is grey (dark theme) or white (welcome page); plotted
    series are saturated colours, so this counts drawn data.
    """
    x0, y0, x1, y1 = box
    a = img[y0:y1, x0:x1].astype(np.int16)
    chroma = a.max(axis=2) - a.min(axis=2)
    return float(np.mean(chroma > 60))


def new_colored_fraction(img: np.ndarray, ref: np.ndarray, box: tuple[int, int, int, int]) -> float:
    """Fraction of pixels in ``box`` strongly coloured in ``img`` but not in ``ref``
    (what was drawn beyond the reference's own coloured chrome and icons)."""
    x0, y0, x1, y1 = box

    def mask(a: np.ndarray) -> np.ndarray:
        a = a[y0:y1, x0:x1].astype(np.int16)
        return (a.max(axis=2) - a.min(axis=2)) > 40

    return float(np.mean(mask(img) & ~mask(ref)))


def changed_fraction(a: np.ndarray, b: np.ndarray, box: tuple[int, int, int, int]) -> float:
    """Fraction of pixels in ``box`` that differ by more than 40 (sum over channels)."""
    x0, y0, x1, y1 = box
    d = np.abs(a[y0:y1, x0:x1].astype(np.int16) - b[y0:y1, x0:x1].astype(np.int16)).sum(axis=2)
    return float(np.mean(d > 40))
