"""A small Chrome DevTools Protocol client for the viewer test: headless Chromium (Debian's ``chromium``), a page,
screenshots. No Selenium or Playwright: Chromium's own ``--remote-debugging-port`` and the ``websockets`` package."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np

FLAGS = ["--headless=new", "--no-sandbox", "--no-first-run", "--no-default-browser-check", "--mute-audio",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--disable-extensions",
         "--disable-background-networking", "--disable-dev-shm-usage"]


def chromium_binary() -> str | None:
    """The installed Chromium, if any."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


class Browser:
    """Headless Chromium with one page driven over CDP."""

    def __init__(self, profile: Path, size=(800, 600), timeout: float = 20.0):
        from websockets.sync.client import connect

        # importing OpenCV points LD_LIBRARY_PATH at its bundled libraries (and MuJoCo sets PYOPENGL_PLATFORM):
        # none of them is Chromium's, so it starts without them
        env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "LD_PRELOAD", "PYOPENGL_PLATFORM")}
        self.proc = subprocess.Popen([chromium_binary(), *FLAGS, f"--window-size={size[0]},{size[1]}",
                                      "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        port_file = Path(profile) / "DevToolsActivePort"
        t0 = time.time()
        while not port_file.exists() or not port_file.read_text().strip():
            if time.time() - t0 > timeout or self.proc.poll() is not None:
                self.close()
                raise RuntimeError("chromium did not start")
            time.sleep(0.05)
        self.port, self.timeout, self.url = int(port_file.read_text().split()[0]), timeout, None
        self._connect = lambda ws: connect(ws, max_size=64 << 20, open_timeout=timeout)
        self.ws = self._connect(self._pages()[0]["webSocketDebuggerUrl"])
        self._id = 0

    def _pages(self) -> list[dict]:
        got = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json", timeout=self.timeout).read())
        return [p for p in got if p["type"] == "page"]

    def _reattach(self) -> None:
        """The page's target went away (a renderer swapped or restarted under load): attach to the page showing
        our URL again, or open it anew."""
        try:
            self.ws.close()
        except Exception:
            pass
        pages = [p for p in self._pages() if self.url and p.get("url", "").startswith(self.url)] or self._pages()
        self.ws = self._connect(pages[0]["webSocketDebuggerUrl"])
        if self.url and not pages[0].get("url", "").startswith(self.url):
            self.goto(self.url)

    def call(self, method: str, timeout: float = 30.0, **params) -> dict:
        """A CDP command on the page; while a navigation swaps the page's renderer the target is briefly "not
        attached": wait and try again (then re-attach)."""
        for attempt in range(20):
            try:
                return self._call(method, timeout, **params)
            except RuntimeError as e:
                if "Not attached" not in str(e) or attempt == 19:
                    raise
                time.sleep(0.25)
                if attempt % 5 == 4:
                    self._reattach()

    def _call(self, method: str, timeout: float = 30.0, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        t0 = time.time()
        while time.time() - t0 < timeout:
            msg = json.loads(self.ws.recv(timeout=timeout))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
        raise TimeoutError(method)

    def evaluate(self, expr: str):
        return self.call("Runtime.evaluate", expression=expr, returnByValue=True).get("result", {}).get("value")

    def goto(self, url: str, timeout: float = 20.0) -> None:
        """Navigate and wait until the page has loaded."""
        self.url = url
        self._call("Page.enable")
        self._call("Page.navigate", url=url)
        t0 = time.time()
        while time.time() - t0 < timeout:
            try:
                if self.evaluate("location.href.startsWith(%s) && document.readyState" % json.dumps(url)) == "complete":
                    return
            except RuntimeError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"{url} did not load in {timeout} s")

    def screenshot(self) -> np.ndarray:
        """The page as RGB (H, W, 3) uint8."""
        import cv2

        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        try:
            self.ws.close()
        except Exception:
            pass
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
