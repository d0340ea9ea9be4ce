"""Open a local HTML page in a real headless Chromium and report what a reader would see.

`load(path)` starts Chromium (Debian's `chromium`, or $CHROMIUM), drives it through the DevTools
protocol over `--remote-debugging-pipe` (the browser reads commands on fd 3 and writes answers
and events on fd 4, JSON messages ended by a NUL byte), waits for the load event and for every
image to be decoded, takes a screenshot, and returns a `PageCheck`: the screenshot, what the page
logged, every request it made (a self-contained page asks only for file:, data: and blob: URLs,
file: ones within its own folder), each image's state, the title and the visible text.
`PageCheck.problems()` lists what is wrong with the page, one line each:

    chromium_or_skip()              # skip without Chromium, fail if PBVS_REQUIRE_BROWSER=1
    check = load(out / "index.html")
    assert check.problems() == []

The browser has no network: host names resolve to nothing, every other request goes to a proxy
that does not exist, and http(s)/ws(s) URLs are blocked in the page. It runs in a process group
of its own, killed with its children however `load` ends.
"""
from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import tempfile
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

import cv2
import numpy as np

WINDOW = (1280, 2000)
NAMES = ("chromium", "chromium-browser", "google-chrome")
REQUIRE_ENV = "PBVS_REQUIRE_BROWSER"


class BrowserError(RuntimeError):
    """Chromium could not be started or driven, or it did not answer in time."""


class BrowserMissing(BrowserError):
    """No Chromium on this machine."""


def find_chromium() -> str | None:
    """$CHROMIUM if set, else the first of chromium, chromium-browser, google-chrome on PATH."""
    named = os.environ.get("CHROMIUM")
    if named:
        return shutil.which(named)
    for name in NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def chromium_or_skip() -> str:
    """The Chromium to use; a test without one is skipped, or fails when $PBVS_REQUIRE_BROWSER=1."""
    import pytest

    found = find_chromium()
    if found is None:
        reason = missing_reason()
        if os.environ.get(REQUIRE_ENV) == "1":
            pytest.fail(f"{reason} ({REQUIRE_ENV}=1)", pytrace=False)
        pytest.skip(reason)
    return found


def missing_reason() -> str:
    named = os.environ.get("CHROMIUM")
    where = f"CHROMIUM={named} is not an executable" if named else (
        "none of " + ", ".join(NAMES) + " is on PATH")
    return f"no Chromium to open pages in: {where} (Debian: apt-get install chromium)"


@dataclass(frozen=True)
class LogEntry:
    """One message the page logged: level 'error' or 'warning'; source 'console' (console.*),
    'exception' (uncaught), or the browser's own log source ('network', 'javascript', ...)."""
    level: str
    source: str
    text: str
    url: str = ""

    def __str__(self) -> str:
        where = f" ({self.url})" if self.url else ""
        return f"{self.source} {self.level}: {self.text}{where}"


@dataclass
class Request:
    """One request of the page: `error` is Chromium's failure text ('' when it loaded),
    `local` whether a self-contained page may make it."""
    url: str
    local: bool
    error: str = ""
    status: int | None = None

    @property
    def failed(self) -> bool:
        return bool(self.error) or not self.local or (self.status is not None and self.status >= 400)

    def __str__(self) -> str:
        reasons = [] if self.local else ["not local: a self-contained page makes no such request"]
        if self.error:
            reasons.append(self.error)
        if self.status is not None and self.status >= 400:
            reasons.append(f"status {self.status}")
        return f"{short(self.url)}: " + "; ".join(reasons or ["ok"])


@dataclass(frozen=True)
class Image:
    """An <img> (or an SVG <image>, tag 'image') after the page loaded and decoded its images."""
    tag: str
    src: str
    complete: bool
    natural_width: int
    natural_height: int

    @property
    def loaded(self) -> bool:
        return self.complete and self.natural_width > 0 and self.natural_height > 0


@dataclass(frozen=True)
class Embed:
    """An <object>, <embed> or <iframe>: what it points at; its loading shows in the requests."""
    tag: str
    src: str


@dataclass(frozen=True)
class Link:
    """An <a href>: `missing` when it points at a file: that does not exist, or at an anchor
    (#id) of this page that no element has. Other schemes are not followed."""
    href: str
    missing: bool


@dataclass
class PageCheck:
    """What Chromium made of one page.

    screenshot: (H, W, 3) uint8 RGB of the window (WINDOW, or the whole page with full_page);
    screenshot_png: the same as Chromium sent it."""
    url: str
    title: str
    text: str
    screenshot_png: bytes
    screenshot: np.ndarray
    errors: list[LogEntry] = field(default_factory=list)
    warnings: list[LogEntry] = field(default_factory=list)
    requests: list[Request] = field(default_factory=list)
    images: list[Image] = field(default_factory=list)
    embeds: list[Embed] = field(default_factory=list)
    links: list[Link] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def failed_requests(self) -> list[Request]:
        return [request for request in self.requests if request.failed]

    @property
    def broken_images(self) -> list[Image]:
        return [image for image in self.images if not image.loaded]

    @property
    def broken_links(self) -> list[Link]:
        return [link for link in self.links if link.missing]

    @cached_property
    def colour_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """The screenshot's distinct colours (packed 0xRRGGBB) and how many pixels have each."""
        rgb = self.screenshot.astype(np.uint32)
        packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
        return np.unique(packed, return_counts=True)

    @property
    def background(self) -> tuple[int, int, int]:
        """The screenshot's most common colour (R, G, B)."""
        colours, counts = self.colour_counts
        packed = int(colours[np.argmax(counts)])
        return packed >> 16, (packed >> 8) & 0xFF, packed & 0xFF

    @property
    def ink(self) -> float:
        """Fraction of the screenshot's pixels that differ from its background colour."""
        counts = self.colour_counts[1]
        return 1.0 - float(counts.max()) / float(counts.sum())

    @property
    def colours(self) -> int:
        """Number of distinct colours in the screenshot."""
        return len(self.colour_counts[0])

    def blank(self, min_ink: float = 1e-4) -> bool:
        """Nothing drawn: fewer than min_ink of the pixels off the background colour. A one-word
        heading draws ~5e-4 of a 1280x2000 window, a figure a few per cent; an empty page, or
        one of a single colour, draws 0."""
        return self.ink < min_ink

    def problems(self) -> list[str]:
        """Everything a reader would find wrong, one line each; [] for a good page."""
        found = [str(entry) for entry in self.errors]
        found += [f"request failed: {request}" for request in self.failed_requests]
        found += [f"image not loaded: <{image.tag}> {short(image.src)} (complete={image.complete}, "
                  f"naturalWidth={image.natural_width})" for image in self.broken_images]
        found += [f"link to nothing: {short(link.href)}" for link in self.broken_links]
        if self.blank():
            found.append(f"blank screenshot: {self.ink:.2e} of the pixels off the background "
                         f"{self.background}, {self.colours} colours")
        return found


def short(url: str, limit: int = 120) -> str:
    return url if len(url) <= limit else url[:limit - 3] + "..."


def load(path: str | os.PathLike, timeout: float = 30.0, full_page: bool = False,
         window: tuple[int, int] = WINDOW) -> PageCheck:
    """Open the HTML file at path in a fresh headless Chromium and check it (see PageCheck).

    timeout [s] bounds the browser's start, and then the visit: BrowserError when it runs out
    (or Chromium fails), BrowserMissing when there is no Chromium, FileNotFoundError for no page.
    full_page: screenshot the whole scrolled page instead of the window (width x height px)."""
    with Chromium(window=window, timeout=timeout) as browser:
        return browser.load(path, timeout, full_page)


def group_members(pgid: int) -> list[int]:
    """The live processes of process group pgid (a zombie is dead: here PID 1 may never reap
    the helpers that outlived the browser's main process by a moment)."""
    members = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            state, _, group = stat.rsplit(")", 1)[1].split()[:3]
            if int(group) == pgid and state != "Z":
                members.append(int(entry))
    return members


class Chromium:
    """One headless Chromium process driven over its DevTools pipe; each load() opens the page
    in a browser context of its own (no cache, storage or events shared between pages).

        with Chromium() as browser:
            first, second = browser.load(a), browser.load(b)
    """

    def __init__(self, executable: str | None = None, window: tuple[int, int] = WINDOW,
                 timeout: float = 30.0) -> None:
        """executable: find_chromium()'s by default; timeout [s] for the browser to start."""
        found = executable or find_chromium()
        if found is None:
            raise BrowserMissing(missing_reason())
        self.executable = found
        self.window = window
        self.timeout = timeout
        self.budget, self.deadline = timeout, 0.0
        self.pid: int | None = None
        self.profile = ""
        self.log_path = ""
        self.to_browser = -1
        self.from_browser = -1
        self.buffer = b""
        self.next_id = 0
        self.events: list[dict[str, Any]] = []
        self.version = ""
        self.awaiting = "start"
        self.entered = False

    def __enter__(self) -> Chromium:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        self.entered = True
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.entered = False
        self.stop()

    def start(self) -> None:
        self.buffer, self.events = b"", []
        self.profile = tempfile.mkdtemp(prefix="pbvs-chromium-")
        self.log_path = os.path.join(self.profile, "stderr.log")
        width, height = self.window
        argv = [
            self.executable, "--headless", "--no-sandbox", "--disable-gpu",
            "--remote-debugging-pipe", f"--user-data-dir={self.profile}",
            f"--window-size={width},{height}", "--hide-scrollbars", "--force-device-scale-factor=1",
            "--force-color-profile=srgb",
            "--no-first-run", "--no-default-browser-check", "--disable-extensions",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-default-apps", "--disable-breakpad", "--disable-crash-reporter",
            "--metrics-recording-only", "--password-store=basic", "--use-mock-keychain",
            "--disable-features=Translate,MediaRouter,OptimizationHints,DialMediaRouteProvider",
            "--mute-audio", "--disable-dev-shm-usage",
            # no network: names resolve to nothing, the rest goes to a port where nothing listens
            "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
            "--proxy-bypass-list=<-loopback>",
            "about:blank"]
        # the browser's ends of two pipes go to its fds 3 (commands) and 4 (answers); ours stay
        # close-on-exec and above 4 so that dup2 never lands on itself
        commands_read, commands_write = (high_fd(fd) for fd in os.pipe())
        answers_read, answers_write = (high_fd(fd) for fd in os.pipe())
        self.to_browser, self.from_browser = commands_write, answers_read
        log = os.open(self.log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
        try:
            self.pid = os.posix_spawn(self.executable, argv, os.environ, setpgroup=0, file_actions=[
                (os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
                (os.POSIX_SPAWN_DUP2, log, 1), (os.POSIX_SPAWN_DUP2, log, 2),
                (os.POSIX_SPAWN_DUP2, commands_read, 3), (os.POSIX_SPAWN_DUP2, answers_write, 4)])
        except OSError as error:
            raise BrowserError(f"cannot start Chromium ({self.executable}): {error}") from None
        finally:
            for fd in (log, commands_read, answers_write):
                os.close(fd)
        os.set_blocking(self.to_browser, False)
        self.budget, self.deadline = self.timeout, time.monotonic() + self.timeout
        self.version = self.call("Browser.getVersion")["product"]

    def stop(self) -> None:
        """Kill the browser's whole process group (its profile is thrown away: nothing to save),
        reap it, and remove the profile."""
        if self.pid is not None:
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            os.waitpid(self.pid, 0)
            # the helpers die on their own schedule: SIGKILLed, one may not have run yet on a loaded machine
            deadline = time.monotonic() + 10.0
            while group_members(self.pid) and time.monotonic() < deadline:
                time.sleep(0.01)
            self.pid = None
        for fd in (self.to_browser, self.from_browser):
            if fd >= 0:
                os.close(fd)
        self.to_browser = self.from_browser = -1
        if self.profile:
            shutil.rmtree(self.profile, ignore_errors=True)
            self.profile = ""

    def stderr_tail(self, lines: int = 8) -> str:
        try:
            text = Path(self.log_path).read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.strip().splitlines()[-lines:])

    # the protocol

    def send_only(self, method: str, session: str | None = None, **params: Any) -> int:
        self.next_id += 1
        message: dict[str, Any] = {"id": self.next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        data = json.dumps(message).encode() + b"\0"
        while data:
            self.wait_ready(self.to_browser, write=True)
            try:
                data = data[os.write(self.to_browser, data):]
            except BlockingIOError:
                continue
            except BrokenPipeError:
                raise self.died() from None
        return self.next_id

    def call(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        """Send a command and return its result; events that arrive meanwhile are kept."""
        self.awaiting = method
        wanted = self.send_only(method, session, **params)
        while True:
            message = self.receive()
            if message.get("id") == wanted:
                if "error" in message:
                    raise BrowserError(f"{method}: {message['error'].get('message', message['error'])}")
                return message.get("result", {})
            if "method" in message:
                self.events.append(message)

    def wait_for(self, method: str, session: str | None = None) -> dict[str, Any]:
        """The first event `method` (of that session), kept events first."""
        self.awaiting = method
        for index, event in enumerate(self.events):
            if event["method"] == method and event.get("sessionId") == session:
                return self.events.pop(index)
        while True:
            message = self.receive()
            if message.get("method") == method and message.get("sessionId") == session:
                return message
            if "method" in message:
                self.events.append(message)

    def receive(self) -> dict[str, Any]:
        while b"\0" not in self.buffer:
            self.wait_ready(self.from_browser, write=False)
            chunk = os.read(self.from_browser, 1 << 20)
            if not chunk:
                raise self.died()
            self.buffer += chunk
        message, self.buffer = self.buffer.split(b"\0", 1)
        return json.loads(message)

    def wait_ready(self, fd: int, write: bool) -> None:
        left = max(self.deadline - time.monotonic(), 0.0)
        ready = select.select([], [fd], [], left)[1] if write else select.select([fd], [], [], left)[0]
        if not ready:
            raise BrowserError(f"Chromium did not answer in time ({self.awaiting}, timeout "
                               f"{self.budget:g} s)" + tail(self.stderr_tail()))

    def died(self) -> BrowserError:
        return BrowserError(f"Chromium ({self.executable}) closed its DevTools pipe"
                            + tail(self.stderr_tail()))

    # one page

    def load(self, path: str | os.PathLike, timeout: float = 30.0,
             full_page: bool = False) -> PageCheck:
        """Open the HTML file at path and check it; see the module function load(). A load
        that fails kills the browser (it may be stuck); the next one starts a new one."""
        page = Path(path).resolve()
        if not page.is_file():
            raise FileNotFoundError(f"no page to open: {page}")
        if not self.entered:
            raise BrowserError("Chromium is not running: use it in a with block")
        if self.pid is None:
            self.start()
        try:
            return self.visit(page, timeout, full_page)
        except BaseException:
            self.stop()
            raise

    def visit(self, page: Path, timeout: float, full_page: bool) -> PageCheck:
        started = time.monotonic()
        self.budget, self.deadline = timeout, started + timeout
        context = self.call("Target.createBrowserContext")["browserContextId"]
        target = self.call("Target.createTarget", url="about:blank",
                           browserContextId=context)["targetId"]
        session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        width, height = self.window
        self.call("Emulation.setDeviceMetricsOverride", session, width=width, height=height,
                  deviceScaleFactor=1, mobile=False)
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable", session)
        try:  # a second wall besides the flags' (an experimental command: best effort)
            self.call("Network.setBlockedURLs", session,
                      urls=["http://*", "https://*", "ws://*", "wss://*", "ftp://*"])
        except BrowserError:
            pass
        self.events = [event for event in self.events if event.get("sessionId") != session]
        url = page.as_uri()
        navigated = self.call("Page.navigate", session, url=url)
        if navigated.get("errorText"):
            raise BrowserError(f"Chromium could not open {url}: {navigated['errorText']}")
        self.wait_for("Page.loadEventFired", session)
        state = self.evaluate(session, PAGE_STATE)
        shot = self.screenshot(session, full_page)
        events = [event for event in self.events if event.get("sessionId") == session]
        self.events = [event for event in self.events if event.get("sessionId") != session]
        self.call("Target.disposeBrowserContext", browserContextId=context)
        errors, warnings = log_entries(events)
        image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)
        return PageCheck(
            url=url, title=state["title"], text=state["text"], screenshot_png=shot,
            screenshot=np.ascontiguousarray(image[..., ::-1]), errors=errors, warnings=warnings,
            requests=requests(events, page.parent),
            images=[Image(i["tag"], i["src"], i["complete"], i["naturalWidth"], i["naturalHeight"])
                    for i in state["images"]],
            embeds=[Embed(e["tag"], e["src"]) for e in state["embeds"]],
            links=[Link(a["href"], a["noAnchor"] or link_to_no_file(a["href"])) for a in state["links"]],
            seconds=time.monotonic() - started)

    def evaluate(self, session: str, expression: str) -> Any:
        answer = self.call("Runtime.evaluate", session, expression=expression, awaitPromise=True,
                           returnByValue=True)
        if "exceptionDetails" in answer:
            raise BrowserError(f"evaluating in the page: {answer['exceptionDetails'].get('text')}")
        return answer["result"]["value"]

    def screenshot(self, session: str, full_page: bool) -> bytes:
        params: dict[str, Any] = {"format": "png"}
        if full_page:
            size = self.evaluate(session, "[document.documentElement.scrollWidth,"
                                          " document.documentElement.scrollHeight]")
            params.update(captureBeyondViewport=True, clip={
                "x": 0, "y": 0, "width": max(size[0], 1), "height": max(size[1], 1), "scale": 1})
        return base64.b64decode(self.call("Page.captureScreenshot", session, **params)["data"])


# Run in the page after its load event: lazy images made eager, every image decoded (a broken
# one rejects, and is reported by its state), fonts ready; then the state of the page.
PAGE_STATE = """(async () => {
  const images = Array.from(document.querySelectorAll('img'));
  for (const img of images) if (img.loading === 'lazy') img.loading = 'eager';
  await Promise.all(images.map(img => img.decode().catch(() => null)));
  await document.fonts.ready;
  await new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)));
  // an SVG <image> has no naturalWidth: the same URL, resolved against the document, is
  // decoded by a probe <img> instead (a missing file then shows twice among the requests)
  const svgImages = await Promise.all(Array.from(document.querySelectorAll('svg image'), async image => {
    const href = image.href.baseVal || image.getAttribute('xlink:href') || '';
    const probe = new Image();
    probe.src = new URL(href, image.baseURI).href;
    await probe.decode().catch(() => null);
    return {tag: 'image', src: probe.src, complete: probe.complete,
            naturalWidth: probe.naturalWidth, naturalHeight: probe.naturalHeight};
  }));
  return {
    title: document.title,
    text: document.body ? document.body.innerText : '',
    images: images.map(img => ({tag: 'img', src: img.currentSrc || img.src,
                                complete: img.complete, naturalWidth: img.naturalWidth,
                                naturalHeight: img.naturalHeight})).concat(svgImages),
    embeds: Array.from(document.querySelectorAll('object, embed, iframe')).map(e => ({
      tag: e.tagName.toLowerCase(), src: e.data || e.src || ''})),
    links: Array.from(document.querySelectorAll('a[href]')).map(a => ({
      href: a.href,
      noAnchor: a.protocol === location.protocol && a.pathname === location.pathname
        && a.hash.length > 1 && !document.getElementById(decodeURIComponent(a.hash.slice(1)))})),
  };
})()"""


def log_entries(events: list[dict[str, Any]]) -> tuple[list[LogEntry], list[LogEntry]]:
    """The page's errors and warnings: console.error/warn/assert, uncaught exceptions, and the
    browser's log (a resource that failed to load, a deprecation, ...)."""
    entries: list[LogEntry] = []
    for event in events:
        params = event.get("params", {})
        if event["method"] == "Runtime.consoleAPICalled":
            level = {"error": "error", "assert": "error", "warning": "warning"}.get(params["type"])
            if level:
                text = " ".join(str(arg.get("value", arg.get("description", "")))
                                for arg in params.get("args", []))
                frames = params.get("stackTrace", {}).get("callFrames", [])
                entries.append(LogEntry(level, "console", text, frames[0]["url"] if frames else ""))
        elif event["method"] == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text", "")
            entries.append(LogEntry("error", "exception", text, details.get("url", "")))
        elif event["method"] == "Log.entryAdded":
            entry = params["entry"]
            if entry["level"] in ("error", "warning"):
                entries.append(LogEntry(entry["level"], entry["source"], entry["text"],
                                        entry.get("url", "")))
    return ([e for e in entries if e.level == "error"], [e for e in entries if e.level == "warning"])


def requests(events: list[dict[str, Any]], folder: Path) -> list[Request]:
    """Every request of the page, in order, with how it ended."""
    made: dict[str, Request] = {}
    for event in events:
        params = event.get("params", {})
        if event["method"] == "Network.requestWillBeSent":
            url = params["request"]["url"]
            made.setdefault(params["requestId"], Request(url, is_local(url, folder)))
            made[params["requestId"]].url = url  # a redirect keeps the id, and the last URL counts
            made[params["requestId"]].local = made[params["requestId"]].local and is_local(url, folder)
        elif event["method"] == "Network.responseReceived" and params["requestId"] in made:
            status = params["response"].get("status")
            if params["response"]["url"].startswith(("http:", "https:")):
                made[params["requestId"]].status = int(status)
        elif event["method"] == "Network.loadingFailed" and params["requestId"] in made:
            blocked = params.get("blockedReason")
            reason = params.get("errorText") or ("blocked" if blocked else "failed")
            if blocked:
                reason += f" ({blocked})"
            made[params["requestId"]].error = reason
    return list(made.values())


def is_local(url: str, folder: Path) -> bool:
    """A URL a self-contained page in folder may load: data:, blob:, about:, or a file within it."""
    parts = urlsplit(url)
    if parts.scheme in ("data", "blob", "about"):
        return True
    if parts.scheme != "file":
        return False
    return Path(unquote(parts.path)).resolve().is_relative_to(folder.resolve())


def link_to_no_file(href: str) -> bool:
    parts = urlsplit(href)
    return parts.scheme == "file" and not Path(unquote(parts.path)).exists()


def high_fd(fd: int) -> int:
    """fd moved to a number above 4 (close-on-exec), so that it can be dup2-ed onto 3 or 4."""
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 5)
    os.close(fd)
    return moved


def tail(text: str) -> str:
    return f"; its last words:\n{text}" if text else ""
