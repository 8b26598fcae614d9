"""A small Chrome DevTools Protocol client over `--remote-debugging-pipe`, no dependencies.

    with Browser(find_chromium()) as browser:
        page = browser.new_page()
        page.navigate(Path("report/index.html").resolve().as_uri())
        page.evaluate("document.title")
        page.screenshot("page.png")
        assert page.errors() == []

Chromium reads '\\0'-terminated JSON messages on its fd 3 and writes them on fd 4: a small
Python started with the two pipe ends (`pass_fds`) moves them there and execs the browser
(`MOVE_FDS_AND_EXEC`). Every wait has a deadline (TimeoutError names what it waited for);
the browser runs in its own process group, killed on close.
Used by tests/closedloop/test_report_browser.py and bench/report.py.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--no-default-browser-check", "--disable-dev-shm-usage", "--disable-extensions",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--remote-debugging-pipe")
MOVE_FDS_AND_EXEC = ("import os, sys; os.dup2(int(sys.argv[1]), 3); os.dup2(int(sys.argv[2]), 4); "
                     "os.execv(sys.argv[3], sys.argv[3:])")
"""Run in the child (a Python started with the two pipe ends): the ends become fds 3 and 4,
then the browser replaces it. No `preexec_fn` (unsafe in a threaded parent such as JAX's),
no shell (dash takes no fd number above 9)."""
INSTALL_HINT = "install Debian's package with `apt-get install chromium`"


def find_chromium() -> str | None:
    """`chromium` on PATH, else /usr/bin/chromium; None when neither is there."""
    found = shutil.which("chromium")
    return found or ("/usr/bin/chromium" if os.access("/usr/bin/chromium", os.X_OK) else None)


def _high_pipe() -> tuple[int, int]:
    """A pipe whose two ends are numbered 10 or more, so that moving them to 3 and 4 in
    the child never overwrites one with the other."""
    ends = os.pipe()
    high = tuple(fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10) for fd in ends)
    for fd in ends:
        os.close(fd)
    return high


class CDPError(RuntimeError):
    """The browser answered a command with an error."""


class Browser:
    """One headless Chromium; `new_page()` opens a tab attached in flat session mode."""

    def __init__(self, executable: str, *, timeout_s: float = 30.0, size=(1280, 900)):
        self.timeout_s = timeout_s
        self.events: list[dict] = []
        self._next_id, self._buffer = 0, b""
        self._profile = tempfile.mkdtemp(prefix="wayfinder-chromium-")
        to_browser_r, self._to_browser = _high_pipe()
        self._from_browser, from_browser_w = _high_pipe()
        argv = [sys.executable, "-I", "-c", MOVE_FDS_AND_EXEC, str(to_browser_r),
                str(from_browser_w), executable, *FLAGS, f"--user-data-dir={self._profile}",
                f"--window-size={size[0]},{size[1]}", "about:blank"]
        self._log = open(Path(self._profile) / "chromium.log", "wb")
        try:
            self.process = subprocess.Popen(argv, pass_fds=(to_browser_r, from_browser_w),
                                            stdin=subprocess.DEVNULL, stdout=self._log,
                                            stderr=subprocess.STDOUT, start_new_session=True)
        except OSError:
            self._release()
            raise
        finally:
            os.close(to_browser_r)
            os.close(from_browser_w)
        try:
            self.call("Target.setDiscoverTargets", discover=True)
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def call(self, method: str, session: str | None = None, timeout_s: float | None = None,
             **params) -> dict:
        """Send one command and return its result (CDPError on an error answer)."""
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session is not None:
            message["sessionId"] = session
        data = json.dumps(message).encode() + b"\0"
        while data:
            data = data[os.write(self._to_browser, data):]
        reply = self._read_until(lambda m: m.get("id") == message["id"], method, timeout_s)
        if "error" in reply:
            raise CDPError(f"{method}: {reply['error'].get('message')}")
        return reply.get("result", {})

    def wait_event(self, method: str, session: str | None = None,
                   timeout_s: float | None = None, since: int = 0) -> dict:
        """The first event `method` (of `session`) received after `self.events[since]`."""
        def match(m):
            return m.get("method") == method and m.get("sessionId") == session

        for event in self.events[since:]:
            if match(event):
                return event
        return self._read_until(match, method, timeout_s)

    def new_page(self) -> Page:
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        page = Page(self, session)
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable", session)
        return page

    def close(self) -> None:
        """Ask the browser to quit, then kill its process group whatever it did."""
        if self.process.poll() is None:
            try:
                self.call("Browser.close", timeout_s=2)
            except (OSError, TimeoutError, CDPError):
                pass
            try:
                self.process.wait(timeout=3)
            except subprocess.TimeoutExpired:
                pass
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait()
        self._release()

    def _release(self) -> None:
        """Close the pipe ends and the log, remove the profile folder."""
        for fd in (self._to_browser, self._from_browser):
            try:
                os.close(fd)
            except OSError:
                pass
        self._log.close()
        shutil.rmtree(self._profile, ignore_errors=True)

    def _read_until(self, match, what: str, timeout_s: float | None) -> dict:
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            while b"\0" in self._buffer:
                raw, self._buffer = self._buffer.split(b"\0", 1)
                message = json.loads(raw)
                if "method" in message:
                    self.events.append(message)
                if match(message):
                    return message
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {what} from Chromium in time{self._log_tail()}")
            ready, _, _ = select.select([self._from_browser], [], [], left)
            if ready:
                chunk = os.read(self._from_browser, 1 << 20)
                if not chunk:
                    raise TimeoutError(f"Chromium closed its pipe while waiting for "
                                       f"{what}{self._log_tail()}")
                self._buffer += chunk

    def _log_tail(self) -> str:
        self._log.flush()
        lines = (Path(self._profile) / "chromium.log").read_text(errors="replace").splitlines()
        return "; its log ends: " + " | ".join(lines[-5:]) if lines else ""


class Page:
    """One tab: navigate, evaluate, screenshot, and the errors its console saw."""

    def __init__(self, browser: Browser, session: str):
        self.browser, self.session = browser, session

    def call(self, method: str, **params) -> dict:
        return self.browser.call(method, self.session, **params)

    def navigate(self, url: str) -> None:
        """Load `url` and wait for its load event."""
        since = len(self.browser.events)
        result = self.call("Page.navigate", url=url)
        if result.get("errorText"):
            raise CDPError(f"navigating to {url}: {result['errorText']}")
        self.browser.wait_event("Page.loadEventFired", self.session, since=since)

    def evaluate(self, expression: str):
        """The value of a JS expression (a promise is awaited); CDPError when it throws."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True,
                           awaitPromise=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise CDPError(f"{expression[:80]!r} threw: "
                           f"{details.get('exception', {}).get('description') or details['text']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float = 10.0, what: str | None = None):
        """Poll a JS expression until it is truthy; its value (TimeoutError after
        `timeout_s`)."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what or expression} did not happen in {timeout_s} s")
            time.sleep(0.02)

    def screenshot(self, path: str | os.PathLike, clip: dict | None = None) -> Path:
        """A PNG of the viewport, or of the page's area `clip` ({x, y, width, height} in CSS
        pixels, beyond the viewport too), written to `path`."""
        params = {"format": "png"}
        if clip is not None:
            params.update(captureBeyondViewport=True, clip={**clip, "scale": 1})
        data = self.call("Page.captureScreenshot", **params)["data"]
        path = Path(path)
        path.write_bytes(base64.b64decode(data))
        return path

    def requested_urls(self) -> list[str]:
        """Every URL the page requested (Network.requestWillBeSent)."""
        return [e["params"]["request"]["url"] for e in self._events("Network.requestWillBeSent")]

    def errors(self) -> list[str]:
        """Uncaught exceptions, console.error calls and error log entries (a failed image or
        script load) seen so far."""
        self.browser.call("Runtime.evaluate", self.session, expression="0")  # drain the pipe
        found = []
        for e in self._events("Runtime.exceptionThrown"):
            details = e["params"]["exceptionDetails"]
            found.append(details.get("exception", {}).get("description") or details["text"])
        for e in self._events("Runtime.consoleAPICalled"):
            if e["params"]["type"] == "error":
                found.append(" ".join(str(a.get("value", a.get("description")))
                                      for a in e["params"]["args"]))
        for e in self._events("Log.entryAdded"):
            entry = e["params"]["entry"]
            if entry["level"] == "error":
                found.append(f"{entry['text']} ({entry.get('url', '')})")
        return found

    def _events(self, method: str) -> list[dict]:
        return [e for e in self.browser.events
                if e.get("method") == method and e.get("sessionId") == self.session]
