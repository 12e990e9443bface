"""The shipped layout in a real viewer: the Lichtblick web app (the open fork of Foxglove Studio) in headless
Chromium, on a log file and on a live run.

The tests unpack shared/viewer/lichtblick-web.tar.zst (in the clone's parent folder) and serve it on
127.0.0.1 with the shipped layout, which the app imports by its `layoutUrl` deep link, as a user does.

- A file: 2 s of tracking-compensated (image on, the default), served with HTTP Range and CORS as the
  app's remote-file source needs (``ds=remote-file``), looked at 1 s in and at the end.
- A live run: ``scara-cosim run tracking-compensated --live 0 --realtime 0.05`` in a subprocess, the app
  connected to it (``ds=foxglove-websocket&ds.url=ws://...``), looked at while the run goes on.

Each checks that every panel carries its title and draws (the 3-D panel the robot's grey links and
blue camera body, the image panel its marks, each plot its series colours; on the file, the status
panel the final message), and that neither the console, nor the panels' own logs, nor the app's
alerts report a problem after loading, except the known harmless ones in IGNORED.

Screenshots (whole window and every panel) go to tests/browser-shots/ (git-ignored) for a person to
look at: *-t1.png and *-end.png of the file, *-live.png of the live run. Needs the bundle,
/usr/bin/chromium (apt-get install chromium) and the `playwright` package (no `playwright install`:
it drives Debian's chromium), and foxglove-sdk for the live run; skips without them, except in CI
($SCARA_COSIM_CI, set by .ci/run), where it fails.
"""

from __future__ import annotations

import functools
import http.server
import importlib.util
import io
import json
import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import threading
import time
import urllib.parse
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from cosim import cli

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]


def _bundle() -> Path:
    """shared/viewer/lichtblick-web.tar.zst beside the clone, or, in a git worktree, beside its main clone."""
    here = REPO.parent / "shared" / "viewer" / "lichtblick-web.tar.zst"
    dot_git = REPO / ".git"
    if not here.is_file() and dot_git.is_file():     # a worktree's .git: "gitdir: MAIN/.git/worktrees/NAME"
        main = Path(dot_git.read_text().partition("gitdir:")[2].strip()).parents[2]
        return main.parent / "shared" / "viewer" / here.name
    return here


BUNDLE = _bundle()
SHOTS = Path(__file__).resolve().parent / "browser-shots"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

# known and harmless; anything else the console, the panel logs or the alerts say after loading fails the test
IGNORED = [
    # the 3-D and image panels look for the display frame before the first /tf message arrives
    r"Frame world not found",
    r"No coordinate frames found",
    r"Missing transform from frame <world> to frame <\(none\)>",   # the grid layer, for the same reason
    r"Missing camera info for topic",      # the image panel, before the first /camera/calibration arrives
    # the camera panel shows an image with the annotations of its time (imageMode.synchronize), which the
    # log writes just after it: for a moment it has the one without the other
    r"Waiting for annotation message with timestamp matching image",
]
# and on a live connection
LIVE_IGNORED = [
    r"/camera/(image|calibration) is not available",   # the image panel, before the first image arrives
    r"Image and calibration topics do not exist",
]
# the live run, in slow motion: the app connects in the first simulated second or two, and looks while the
# image error is still a few pixels (below one, the measured marks hide under the desired ones); the
# stream is then light enough for a loaded machine's browser. Long enough to be looked at, panel logs and
# alerts read too (minutes on a loaded machine: 30 s simulated take 10 minutes); the test stops it.
LIVE_RUN = ["--realtime", "0.05", "--set", "stop_time=30"]

# RGB of the marks (cosim.record.messages: measured green, desired red), the camera body, and the app's plot
# palette, series by series
TOOL, TARGET, CAMERA = (26, 230, 51), (242, 51, 38), (51, 115, 242)
PLOT_COLOURS = [(0x4e, 0x98, 0xe2), (0xf5, 0x77, 0x4d), (0xf7, 0xdf, 0x71), (0x5c, 0xd6, 0xa9),
                (0x61, 0xcb, 0xff), (0xa3, 0x95, 0xe2)]


def _require(ok: bool, why: str) -> None:
    if not ok:
        if os.environ.get("SCARA_COSIM_CI"):
            pytest.fail(f"{why} (CI must run the browser test)")
        pytest.skip(why)


# -- serving the app, the layout and the log ----------------------------------------------------------

class _Server(http.server.SimpleHTTPRequestHandler):
    """The app's folder at /, the log and the layout at /data/NAME; byte ranges (206) and CORS."""

    files: dict[str, Path] = {}

    def log_message(self, *args):
        pass

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Expose-Headers", "Accept-Ranges, Content-Length, Content-Range")
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def do_GET(self):
        path = urllib.parse.unquote(urllib.parse.urlsplit(self.path).path)
        local = self.files.get(path[len("/data/"):]) if path.startswith("/data/") else None
        if local is None:
            return super().do_GET()
        size = local.stat().st_size
        first, last = 0, size - 1
        ranged = re.fullmatch(r"bytes=(\d*)-(\d*)", self.headers.get("Range", ""))
        if ranged and ranged.group(1):
            first, last = int(ranged.group(1)), min(int(ranged.group(2) or last), last)
        elif ranged and ranged.group(2):
            first = max(0, size - int(ranged.group(2)))
        self.send_response(206 if ranged else 200)
        if ranged:
            self.send_header("Content-Range", f"bytes {first}-{last}/{size}")
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Length", str(last - first + 1))
        self.end_headers()
        with open(local, "rb") as f:
            f.seek(first)
            try:
                self.wfile.write(f.read(last - first + 1))
            except (BrokenPipeError, ConnectionResetError):
                pass    # the app drops its first whole-file request on purpose


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    """The app and the shipped layout served on 127.0.0.1: {"base": URL, "layout": its JSON, "files": what
    /data/ serves, "url": the app's URL for a data source}."""
    try:
        import zstandard
        from playwright.sync_api import sync_playwright  # noqa: F401
    except ImportError as exc:
        _require(False, f"no playwright ({exc}): pip install playwright")
    _require(BUNDLE.is_file(), f"no viewer bundle at {BUNDLE}")
    _require(Path(CHROMIUM).is_file(), "no chromium: apt-get install chromium")
    tmp = tmp_path_factory.mktemp("browser")
    with open(BUNDLE, "rb") as raw, zstandard.ZstdDecompressor().stream_reader(raw) as stream, \
            tarfile.open(fileobj=stream, mode="r|") as tar:
        tar.extractall(tmp / "app", filter="data")
    folder = next(p.parent for p in (tmp / "app").rglob("index.html"))
    layout = tmp / "layout.json"
    layout.write_text((resources.files("cosim.record") / "layout.json").read_text())

    _Server.files = {"layout.json": layout}
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Server, directory=str(folder)))
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    base = f"http://127.0.0.1:{httpd.server_address[1]}"

    def url(ds: str, ds_url: str) -> str:
        query = {"ds": ds, "ds.url": ds_url, "layoutUrl": f"{base}/data/layout.json"}
        return f"{base}/?" + urllib.parse.urlencode(query)
    yield {"base": base, "layout": json.loads(layout.read_text()), "files": _Server.files, "url": url}
    httpd.shutdown()
    httpd.server_close()


@pytest.fixture(scope="module")
def shots():
    """tests/browser-shots/, emptied of the last session's screenshots."""
    SHOTS.mkdir(exist_ok=True)
    for old in [*SHOTS.glob("*.png"), *SHOTS.glob("*.jpg")]:
        old.unlink()
    return SHOTS


# -- pixels ------------------------------------------------------------------------------------------

def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image    # matplotlib's dependency
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _near(img: np.ndarray, rgb, tol: int = 30) -> int:
    """How many pixels lie within `tol` of the colour `rgb` in every channel."""
    return int((np.abs(img - np.array(rgb)).max(axis=2) <= tol).sum())


def _hue(img: np.ndarray) -> np.ndarray:
    """Hue (degrees) of each pixel; blending a line into a white or black background keeps it."""
    r, g, b = (img[..., k] / 255 for k in range(3))
    return np.degrees(np.arctan2(np.sqrt(3) * (g - b), 2 * r - g - b)) % 360


def _of_hue(img: np.ndarray, rgb, within: float = 6, chroma: int = 30) -> int:
    """How many clearly coloured pixels have the hue of `rgb`: a plot's series, a mark."""
    ref = _hue(np.array([[rgb]]))[0, 0]
    diff = np.abs((_hue(img) - ref + 180) % 360 - 180)
    return int(((np.ptp(img, axis=2) >= chroma) & (diff <= within)).sum())


# -- the browser -------------------------------------------------------------------------------------

# How Chromium draws without a GPU. WebGL on Mesa's llvmpipe through ANGLE's EGL backend, and the page
# composited in software: Chromium's own choices here (SwiftShader for WebGL, with
# --use-angle=swiftshader also for compositing) cost far more. Measured on the 2-core machine (load 7-9):
# with SwiftShader compositing the GPU process spent 19 of 20 s swapping the 1920 x 1200 window (215 ms a
# frame), and every WebGL call that waits for it (getContext, getExtension, shader logs) held the page's
# main thread, 10 s at once; with software compositing each WebGL canvas is read back once a frame, 214 ms
# (SwiftShader) against 73 ms (llvmpipe). The file test took 73 s in the browser before and 49 s after; the
# slow-motion live test 448 s (failed: the app fell behind) and 63 s. --ignore-gpu-blocklist: without
# it Chromium refuses WebGL on llvmpipe.
SOFTWARE_GL = ["--use-gl=angle", "--use-angle=gl-egl", "--ignore-gpu-blocklist", "--disable-gpu-compositing"]


def _require_webgl(page) -> None:
    """The page has WebGL 2 on Mesa's llvmpipe (the 3-D and image panels draw with it)."""
    renderer = page.evaluate("""() => {
        const gl = document.createElement("canvas").getContext("webgl2");
        const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
        return gl ? (info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : "unknown") : null; }""")
    _require(renderer is not None and "llvmpipe" in renderer,
             f"no WebGL on Mesa's llvmpipe ({renderer}): apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri")


@contextmanager
def _browser(label: str):
    """A headless Chromium page (1920 x 1200, WebGL in software: SOFTWARE_GL) and the list its console,
    page errors and failed requests are written to, in order (saved as console-label.log)."""
    from playwright.sync_api import sync_playwright
    lines: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox", *SOFTWARE_GL])
        try:
            page = browser.new_page(viewport={"width": 1920, "height": 1200})
            _require_webgl(page)
            page.set_default_timeout(90_000)     # a screenshot waits for a frame: slow while a live stream floods it
            _listen(page, lines)
            yield page, lines
        finally:
            browser.close()
            (SHOTS / f"console-{label}.log").write_text("\n".join(lines) + "\n")


def _listen(page, lines: list[str], said: list[float] | None = None) -> None:
    """Write the page's console, page errors and failed requests to `lines` (and, given `said`, the
    time.monotonic() of each to it)."""
    def add(line: str) -> None:
        lines.append(line)
        if said is not None:
            said.append(time.monotonic())
    page.on("console", lambda m: add(f"console.{m.type}: {m.text}"))
    page.on("pageerror", lambda e: add(f"pageerror: {e}"))
    page.on("requestfailed", lambda r: None if "/data/" in r.url and "ERR_ABORTED" in str(r.failure)
            else add(f"requestfailed: {r.url} {r.failure}"))


def _panels(page, config) -> dict:
    """Every panel of the layout, once it is there; the left sidebar closed (the app opens it)."""
    panels = {pid: page.locator(f'[data-testid="panel-mouseenter-container {pid}"]').first for pid in config}
    for panel in panels.values():
        panel.wait_for(timeout=120_000)
    sidebar = page.get_by_test_id("sidebar-left")
    if sidebar.count() and sidebar.is_visible():        # give the panels the room
        page.get_by_test_id("left-sidebar-button").click()
        page.wait_for_timeout(500)
    return panels


def _shoot(page, panels, label: str, jpeg: bool = False) -> dict:
    """A screenshot of the window (window-label.png) and every panel cut from it (ID-label.png); the
    panels' pixels by id. One capture: on a live stream each waits for frames the software renderer
    draws slowly (half a minute a panel on a loaded machine). `jpeg`: a quicker capture (quality 90),
    saved as the window only (window-label.jpg)."""
    from PIL import Image
    if jpeg:
        window = _rgb(page.screenshot(path=str(SHOTS / f"window-{label}.jpg"), type="jpeg", quality=90))
    else:
        window = _rgb(page.screenshot(path=str(SHOTS / f"window-{label}.png")))
    out = {}
    for pid, panel in panels.items():
        box = panel.bounding_box()
        x, y, w, h = (round(box[k]) for k in ("x", "y", "width", "height"))
        out[pid] = window[y:y + h, x:x + w]
        if not jpeg:
            Image.fromarray(out[pid].astype(np.uint8)).save(SHOTS / f"{_file(pid)}-{label}.png")
    return out


def _coinciding(log_path, until_s: float) -> set[str]:
    """The robot plot's series ("Plot!robot/k") that lie under another series at every point up to
    `until_s` (within a hundredth of the span of all of them: less than a pixel of the panel), as
    X_hat / X does for estimates that have not moved from the same start: drawn, but hidden."""
    from cosim.record.reader import read_run_log
    log = read_run_log(log_path)
    t = log.times_s("cosim/estimates")
    ratios = log.channel("cosim/estimates").array("X_ratio")[t <= until_s]
    tol = (ratios.max() - ratios.min()) / 100
    return {f"Plot!robot/{k}" for k in range(ratios.shape[1])
            if any(np.abs(ratios[:, k] - ratios[:, j]).max() < tol for j in range(ratios.shape[1]) if j != k)}


def _drawing(config, shots: dict, hidden: set[str] = frozenset()) -> dict[str, str]:
    """What the panels do not draw (empty: all of it), by what it is: the robot's grey links and blue camera
    body, the image's red and green marks, every plot series in its colour but those `hidden` under
    another that has the same values."""
    missing = {}
    robot = shots["3D!robot"]
    greys = int(((np.ptp(robot, axis=2) < 12) & (robot.max(axis=2) > 50) & (robot.max(axis=2) < 170)).sum())
    if greys <= 2000:
        missing["links"] = f"3-D panel: no grey robot links ({greys} px)"
    if _near(robot, CAMERA) <= 1000:
        missing["camera"] = f"3-D panel: no blue camera body ({_near(robot, CAMERA)} px)"
    image = shots["Image!camera"]
    if _of_hue(image, TARGET) <= 100:
        missing["desired"] = f"image panel: no red desired marks ({_of_hue(image, TARGET)} px)"
    if _of_hue(image, TOOL) <= 20:
        missing["measured"] = f"image panel: no green measured marks ({_of_hue(image, TOOL)} px)"
    for pid, cfg in config.items():
        if pid.startswith("Plot!"):
            data = shots[pid][30:, cfg["sidebarDimension"] + 10:]   # below the title, right of the legend
            for k, path in enumerate(cfg["paths"]):
                n = _of_hue(data, PLOT_COLOURS[k])
                if n <= 100 and f"{pid}/{k}" not in hidden:
                    missing[f"{pid}/{k}"] = f"{pid}: series {k} ({path['label']}) drew {n} pixels"
    return missing


def _titles_shown(config, texts: dict) -> None:
    """Every panel shows its title (Lichtblick reads lichtblickPanelTitle, Foxglove foxglovePanelTitle)."""
    for pid, cfg in config.items():
        assert cfg["lichtblickPanelTitle"] == cfg["foxglovePanelTitle"]
        if not pid.startswith("RawMessages!"):      # its bar shows the topic instead
            assert cfg["lichtblickPanelTitle"] in texts[pid], f"{pid} does not show its title"


def _no_problems(lines: list[str], panel_logs: dict, alerts: list[str], ignored=IGNORED) -> None:
    def problems(found):
        return [x for x in found if not any(re.search(p, x) for p in ignored)]
    after = [x for x in lines if re.match(r"(console\.(warning|error)|pageerror|requestfailed)", x)]
    assert not problems(after), "the console after loading:\n" + "\n".join(problems(after))
    for pid, entries in panel_logs.items():
        assert not problems(entries), f"{pid}'s log: {problems(entries)}"
    assert not problems(alerts), f"alerts: {problems(alerts)}"


# -- the tests ---------------------------------------------------------------------------------------

def test_the_shipped_layout_shows_a_fresh_log_in_a_real_viewer(app, shots, fmu_dir, tmp_path):
    log = tmp_path / "tc.mcap"
    assert cli.main(["run", "tracking-compensated", "--set", "stop_time=2", "--quiet", "--fmu-dir", str(fmu_dir),
                     "--out", str(log)]) == 0
    app["files"]["tc.mcap"] = log
    config = app["layout"]["configById"]
    started = time.monotonic()
    with _browser("file") as (page, lines):
        page.goto(app["url"]("remote-file", f"{app['base']}/data/tc.mcap"), wait_until="domcontentloaded")
        # the log is open when the play button is enabled, and read when the loading bar is gone
        play = page.get_by_test_id("play-button")
        play.wait_for(state="visible", timeout=120_000)
        deadline = time.monotonic() + 120
        while not play.is_enabled():
            assert time.monotonic() < deadline, "the log never opened (the play button stayed disabled)"
            page.wait_for_timeout(250)
        panels = _panels(page, config)
        page.get_by_test_id("progress-plot").wait_for(state="hidden", timeout=120_000)
        loaded = len(lines)

        drawn, status = {}, {}
        for label, t in (("t1", 1.0), ("end", 2.0)):
            _seek(page, t)
            page.wait_for_timeout(4000)
            drawn[label] = _shoot(page, panels, label)
            status[label] = panels["RawMessages!status"].inner_text()
        texts = {pid: panel.inner_text() for pid, panel in panels.items()}
        panel_logs = {pid: _panel_log(page, panel) for pid, panel in panels.items()}
        alerts = _alerts(page)
        page.screenshot(path=str(SHOTS / "alerts.png"))
    print(f"\nbrowser screenshots in {SHOTS} ({time.monotonic() - started:.0f} s in the browser)")

    _titles_shown(config, texts)
    for label, panel_shots in drawn.items():
        missing = _drawing(config, panel_shots, _coinciding(log, 2.0))
        assert not missing, f"at {label}: " + "; ".join(missing.values())
    assert "run complete" in texts["RawMessages!status"]
    # the status panel is not empty while the log plays: its first message, at t = 0, names the run
    assert "run of tracking-compensated started" in status["t1"], status["t1"]
    _no_problems(lines[loaded:], panel_logs, alerts)


def test_the_shipped_layout_shows_a_live_run(app, shots, fmu_dir, tmp_path):
    _require(importlib.util.find_spec("foxglove") is not None, "no foxglove-sdk: pip install 'scara-cosim[live]'")
    config = app["layout"]["configById"]
    # what the robot plot cannot show apart in the seconds the test looks: the same run, logged to a file
    same = tmp_path / "same.mcap"
    assert cli.main(["run", "tracking-compensated", "--set", "stop_time=5", "--quiet", "--fmu-dir", str(fmu_dir),
                     "--out", str(same)]) == 0
    hidden = _coinciding(same, 5.0)
    started = time.monotonic()
    with _browser("live") as (page, lines):
        proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", "tracking-compensated", "--quiet", "--fmu-dir",
                                 str(fmu_dir), "--out", str(tmp_path / "live.mcap"), "--live", "0", *LIVE_RUN],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=REPO,
                                env=dict(os.environ, PYTHONPATH=str(REPO)), preexec_fn=_default_signals)
        try:    # whatever happens, the run is stopped
            line = proc.stderr.readline()
            found = re.match(r"live view on ws://127\.0\.0\.1:(\d+) ", line)
            assert found, line + proc.stderr.read()
            port = int(found.group(1))
            threading.Thread(target=proc.stderr.read, daemon=True).start()    # never a full pipe that stops it
            _listening(port, proc)      # the server listens from the run's first message on
            page.goto(app["url"]("foxglove-websocket", f"ws://127.0.0.1:{port}"), wait_until="domcontentloaded")
            panels = _panels(page, config)
            loaded = len(lines)
            # the panels draw as the data comes: look until each thing was drawn once, while the run goes on
            # (the measured marks can be hidden under the desired ones at one look, joint 3's zero velocity
            # error under the other two's lines)
            deadline, missing, looks = time.monotonic() + 120, None, 0
            while missing is None or missing and time.monotonic() < deadline:
                assert proc.poll() is None, f"the run ended before the panels drew: {missing}"
                now = _drawing(config, _shoot(page, panels, "live" if missing is None else "live-last"), hidden)
                missing = now if missing is None else {k: v for k, v in missing.items() if k in now}
                looks += 1
            assert not missing, f"live, in {looks} looks: " + "; ".join(missing.values())
            assert proc.poll() is None, "the run ended while the test looked: what it saw may not have been live"
            rows = _plot_csv(page, panels["Plot!theta"])
            texts = {pid: panel.inner_text() for pid, panel in panels.items()}
            panel_logs = {pid: _panel_log(page, panel) for pid, panel in panels.items()}
            alerts = _alerts(page)
            page.screenshot(path=str(SHOTS / "alerts-live.png"))
            said = lines[loaded:]       # up to here: stopping the run disconnects the app, which says so
            assert proc.poll() is None, "the run ended before the test read the alerts (the disconnection's)"
        finally:
            proc.kill()
            proc.wait()
    print(f"\nlive screenshots in {SHOTS} ({time.monotonic() - started:.0f} s in the browser, {looks} looks)")
    _titles_shown(config, texts)
    _no_problems(said, panel_logs, alerts, IGNORED + LIVE_IGNORED)
    # the app connected after the run had started (it loads meanwhile), and its plots count simulated time
    # from the run's start, not from the connection: each point's x ("elapsed time") is its receive time
    # (the server's clock) less the log's first log time, and only grows
    from mcap.reader import make_reader
    with open(same, "rb") as f:
        t0 = min(m.log_time for _, _, m in make_reader(f).iter_messages()) / 1e9
    x, receive = np.array([r["x"] for r in rows]), np.array([r["receive"] for r in rows])
    assert len(rows) > 10 and receive.min() - t0 > 0.05, (len(rows), receive[:3])
    assert np.abs(x - (receive - t0)).max() < 1e-6, (x[:3], receive[:3])
    for series in {r["topic"] for r in rows}:
        assert (np.diff([r["x"] for r in rows if r["topic"] == series]) >= 0).all(), f"{series} runs back in time"


# the whole default run at real time, and how soon and how far it must be seen
WHOLE_RUN = ["--realtime", "1"]
WHOLE_RUN_S = 12.6
FIRST_PAINT_S = 1.0
JOIN_AT_S = 3.0        # the second page's connection goes through then (it was loaded before the run)
CUT_AT_S = 6.0         # and is cut then, as a network drops it: the app reconnects 3 s later
CSV_AT_S = 10.5        # both pages' plot data is read then
# what the app says when a server drops it: never, while the run goes on
BACKLOG_FULL = r"Disconnected|message backlog"        # the server's, never
DISCONNECTED = r"ws:connection-failed|Connection failed|WebSocket error"
# and what it says, harmless, when a second page connects and its panels set up while the first draws
WHOLE_IGNORED = [r"called render done function twice", r"Disposing renderer",
                 r"Panel action resulted in identical config"]


@pytest.mark.xfail(strict=False, reason=(
    "measured on the 2-core machine shared by several sessions (load 1 to 10), with SOFTWARE_GL: the page's "
    "main thread is saturated while the stream goes on, not by WebGL setup but by the app's own work (at "
    "--realtime 0.25 busy 5.7 of 6 s: timers 2.7 s, frames 1.2 s with the WebGL read-backs, worker messages "
    "1.0 s), so it makes 1 to 6 main frames a second, no screencast frame, and a screenshot's redraw request "
    "reaches it 13-14 s late; at --realtime 1 the first screenshot comes back at 15.8-18.6 s, after the run "
    "(15.8 s with the load at 1 when it started), and the first plot point the page keeps is at 1.8-4.6 s; the "
    "browser alone used 1.4 of the 2 cores. With SwiftShader compositing (the earlier "
    "flags) the first 8.6-10 s went to WebGL calls waiting on the GPU process. The server side "
    "(cosim/record/live.py, tests/test_live.py) holds. A machine with a GPU, or two idle cores, may pass it"))
def test_the_shipped_layout_shows_a_whole_live_run_at_real_time(app, shots, fmu_dir, tmp_path):
    """The default run at --realtime 1 from its first message to its end, watched by a page that was
    open before it started, and by a second one that connects mid-run, is cut off and reconnects: the
    first page's panels paint within a second of the start, the robot moves, the image's marks show, it
    is never disconnected, and both pages' plots count simulated time from the run's start. Every
    criterion is checked and the failures are reported together."""
    _require(importlib.util.find_spec("foxglove") is not None, "no foxglove-sdk: pip install 'scara-cosim[live]'")
    config = app["layout"]["configById"]
    log = tmp_path / "live.mcap"
    first, second = _Relay(), _Relay()
    looks, said, csv, proc = [], [], {}, None
    with _browser("whole") as (page, lines):
        try:    # whatever happens, the run is stopped
            other = page.context.browser.new_page(viewport={"width": 1920, "height": 1200})
            other.set_default_timeout(90_000)
            other_lines: list[str] = []
            _listen(other, other_lines)
            for pg, relay in ((other, second), (page, first)):
                pg.goto(app["url"]("foxglove-websocket", f"ws://127.0.0.1:{relay.port}"), wait_until="domcontentloaded")
            panels, other_panels = _panels(page, config), _panels(other, config)
            page.bring_to_front()
            # the app gives up a connection not open in 10 s and tries again 3 s later: start the run
            # just after a fresh try, so that its connection is waiting when the server listens
            first.wait_for_client(60, fresh=True)
            page.wait_for_timeout(200)       # what the app said so far (on the try it gave up) is heard now
            _listen(page, [], said)          # from here on, each line's time too
            loaded = len(lines)
            proc = subprocess.Popen([sys.executable, "-m", "cosim", "run", "tracking-compensated", "--quiet",
                                     "--fmu-dir", str(fmu_dir), "--out", str(log), "--live", "0", *WHOLE_RUN],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=REPO,
                                    env=dict(os.environ, PYTHONPATH=str(REPO)), preexec_fn=_default_signals)
            line = proc.stderr.readline()
            found = re.match(r"live view on ws://127\.0\.0\.1:(\d+) ", line)
            assert found, line + proc.stderr.read()
            threading.Thread(target=proc.stderr.read, daemon=True).start()    # never a full pipe that stops it
            first.upstream = int(found.group(1))
            start = first.wait_for_server(60, proc)      # the run's first message: the server listens from it
            stopped: list[float] = []    # when the run ended (the screenshots may wait past it)
            threading.Thread(target=lambda: (proc.wait(), stopped.append(time.monotonic())), daemon=True).start()
            # on the test's clock, not the page's: a screenshot waits for the page to draw
            timers = [threading.Timer(JOIN_AT_S, setattr, (second, "upstream", first.upstream)),
                      threading.Timer(CUT_AT_S, second.cut)]
            for timer in timers:
                timer.daemon = True
                timer.start()
            while proc.poll() is None:
                now = time.monotonic() - start
                if not csv and now >= CSV_AT_S:
                    csv = {"first": (time.monotonic() - start, _plot_csv(page, panels["Plot!theta"])),
                           "second": (time.monotonic() - start, _plot_csv(other, other_panels["Plot!theta"]))}
                    page.bring_to_front()
                    continue
                asked = time.monotonic() - start
                shot = _shoot(page, panels, f"whole-{len(looks)}", jpeg=True)
                looks.append((asked, time.monotonic() - start, _drawing(config, shot), shot["3D!robot"][::2, ::2]))
            assert proc.wait() == 0
            while not stopped:
                time.sleep(0.01)
            ended = stopped[0]
            if not csv:     # the pages did not answer while the run went on: what they hold now
                csv = {"first": (time.monotonic() - start, _plot_csv(page, panels["Plot!theta"])),
                       "second": (time.monotonic() - start, _plot_csv(other, other_panels["Plot!theta"]))}
        finally:
            if proc is not None:
                proc.kill()
                proc.wait()
    print(f"\nwhole live run: looks asked at / returned at (s from the start): "
          + ", ".join(f"{a:.1f}/{r:.1f}" for a, r, *_ in looks))
    failed = []

    # painted within a second of the start: every plot a series, the 3-D panel the robot, the image its marks
    def painted(missing: dict) -> set[str]:
        out = set()
        if not {"links", "camera"} & set(missing):
            out.add("3D!robot")
        if not {"desired", "measured"} & set(missing):
            out.add("Image!camera")
        out |= {pid for pid, cfg in config.items() if pid.startswith("Plot!")
                and any(f"{pid}/{k}" not in missing for k in range(len(cfg["paths"])))}
        return out
    every = {pid for pid in config if not pid.startswith("RawMessages!")}
    early = [missing for _, returned, missing, _ in looks if returned <= FIRST_PAINT_S]
    if not early:
        failed.append(f"no screenshot came back within {FIRST_PAINT_S} s of the start (the first at "
                      f"{looks[0][1]:.1f} s: the page did not draw a frame)" if looks else "no screenshot")
    elif painted(early[-1]) != every:
        failed.append(f"within {FIRST_PAINT_S} s, not painted: {sorted(every - painted(early[-1]))}")
    # over the run, every series, link and mark drawn once (some lie under others at times)
    never = set.intersection(*(set(missing) for _, _, missing, _ in looks)) if looks else {"everything"}
    never -= _coinciding(log, WHOLE_RUN_S)
    if never:
        failed.append("never drawn while the run went on: " + ", ".join(sorted(never)))
    # the robot moves: its 3-D panel differs between two looks
    drawn = [robot for _, _, missing, robot in looks if not {"links", "camera"} & set(missing)]
    moved = max(((np.abs(a - b).max(axis=2) > 40).mean() for a in drawn for b in drawn), default=0)
    if moved < 0.005:
        failed.append(f"the robot did not move in {len(drawn)} looks that drew it ({moved:.4f} of the panel)")
    # never disconnected while the run went on: the server never said so, the app never lost it (after the
    # run, the app says it lost the server; each line's time is when the test heard it, a little later)
    during = [x for x, t in zip(lines[loaded:], said) if t < ended]
    told = [x for x in lines[loaded:] if re.search(BACKLOG_FULL, x)] + \
        [x for x in during if re.search(DISCONNECTED, x)]
    if first.opened != 1 or told:
        failed.append(f"the first page connected {first.opened} times; it was told: {told}")
    try:
        _no_problems(during, {}, [], IGNORED + LIVE_IGNORED + WHOLE_IGNORED)
    except AssertionError as exc:
        failed.append(str(exc))

    # the plots' time axis is simulated time from the run's start, on both pages: each point's x (elapsed
    # time) is its receive time (the server's clock, simulated) less the log's first log time, only grows,
    # and reaches the run's time when the data was read
    from mcap.reader import make_reader
    with open(log, "rb") as f:
        t0 = min(m.log_time for _, _, m in make_reader(f).iter_messages()) / 1e9
    for name, (read_at, rows) in csv.items() or [("both", (0, []))]:
        for series in sorted({r["topic"] for r in rows}) or ["any"]:
            x = np.array([r["x"] for r in rows if r["topic"] == series])
            receive = np.array([r["receive"] for r in rows if r["topic"] == series])
            if not len(x):
                failed.append(f"{name} page: no plot data")
                continue
            if np.abs(x - (receive - t0)).max() > 1e-6:
                failed.append(f"{name} page, {series}: x is not simulated time from the start: x {x[:3]}, "
                              f"receive time {receive[:3]}")
            if (np.diff(x) < 0).any():
                failed.append(f"{name} page, {series}: runs back in time at x = {x[1:][np.diff(x) < 0][:3]}")
            if x[-1] < read_at - 3:
                failed.append(f"{name} page, {series}: read at {read_at:.1f} s, the last point at {x[-1]:.1f} s")
            if name == "first" and x[0] > FIRST_PAINT_S:
                failed.append(f"first page, {series}: the first point at {x[0]:.2f} s")
            if name == "second" and not (x[0] > JOIN_AT_S - 0.5 and np.diff(x).max() > 2):
                failed.append(f"second page, {series}: joined at {JOIN_AT_S} s and cut off at {CUT_AT_S} s, "
                              f"but its points start at {x[0]:.2f} s with gaps of at most {np.diff(x).max():.2f} s")
    if second.opened < 2:
        failed.append(f"the second page connected {second.opened} times (it should have come back after the cut)")
    assert not failed, "\n".join(failed)


class _Relay:
    """A TCP port in the test that passes each connection on, byte for byte, to the run's live server
    (`upstream`) once that listens. The app retries a refused connection every 3 s, so pointed at the
    server it would connect up to 3 s into the run; pointed here before the run, its connection waits
    and goes through when the server listens. `cut` drops every connection, as a network does."""

    def __init__(self):
        self._sock = socket.create_server(("127.0.0.1", 0))
        self.port = self._sock.getsockname()[1]
        self.upstream: int | None = None
        self.clients: list[float] = []     # time.monotonic() of each connection from the app
        self.opened: int = 0               # how many went through to the server
        self.first_open: float | None = None
        self.closed_at: float | None = None   # when the server first closed one
        self.cut_at: float | None = None
        self._pairs: list = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except OSError:
                return
            self.clients.append(time.monotonic())
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn) -> None:
        waiting = b""         # what the app sent meanwhile (its handshake), for the server
        while True:
            if select.select([conn], [], [], 0.005)[0]:
                got = conn.recv(1 << 16)
                if not got:   # the app gave up this one (it does after 10 s) and will try again
                    conn.close()
                    return
                waiting += got
            if self.upstream is not None:
                try:
                    up = socket.create_connection(("127.0.0.1", self.upstream), timeout=1)
                    break
                except OSError:
                    pass
        up.settimeout(None)
        up.sendall(waiting)
        self.opened += 1
        self.first_open = self.first_open or time.monotonic()
        self._pairs.append((conn, up))
        threading.Thread(target=self._pump, args=(up, conn, True), daemon=True).start()
        self._pump(conn, up, False)

    def _pump(self, src, dst, from_server: bool) -> None:
        try:
            while data := src.recv(1 << 16):
                dst.sendall(data)
        except OSError:
            pass
        if from_server and self.closed_at is None and self.cut_at is None:
            self.closed_at = time.monotonic()
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def wait_for_client(self, timeout: float, fresh: bool = False) -> None:
        """Until the app connects (`fresh`: again, after this call)."""
        deadline, before = time.monotonic() + timeout, len(self.clients) if fresh else 0
        while len(self.clients) <= before:
            assert time.monotonic() < deadline, "the app never connected"
            time.sleep(0.02)

    def wait_for_server(self, timeout: float, proc) -> float:
        """When the app's waiting connection went through to the server (time.monotonic())."""
        deadline = time.monotonic() + timeout
        while self.first_open is None:
            assert proc.poll() is None and time.monotonic() < deadline, "the live server never listened"
            time.sleep(0.005)
        return self.first_open

    def cut(self) -> None:
        self.cut_at = time.monotonic()
        for pair in self._pairs:
            for s in pair:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass


def _plot_csv(page, panel) -> list[dict]:
    """The plot's data as the app exports it (the panel's menu: Download plot data as CSV): one row a
    point, x its "elapsed time" (s), receive its "receive time" (s), topic the series' label."""
    import csv as _csv
    panel.hover()
    with page.expect_download(timeout=90_000) as download:   # the plot worker answers late under a stream
        panel.click(button="right", position={"x": panel.bounding_box()["width"] / 2, "y": 80})
        page.get_by_text("Download plot data as CSV").click()
    text = Path(download.value.path()).read_text()
    rows = list(_csv.reader(io.StringIO(text)))
    assert rows[0][:2] == ["elapsed time", "receive time"] and rows[0][3] == "topic", rows[0]
    return [{"x": float(r[0]), "receive": float(r[1]), "topic": r[3]} for r in rows[1:] if r]


def _default_signals() -> None:
    """In the run's child: the default SIGINT (a pytest in the background may have it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _listening(port: int, proc, timeout: float = 60) -> None:
    """Wait until something accepts connections on 127.0.0.1:`port`."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, "the live server never listened"
            time.sleep(0.1)


def _seek(page, seconds: float) -> None:
    """Type a time (s; the log starts at 0) into the playback bar's field."""
    field = page.get_by_test_id("PlaybackTime-text").locator("input")
    if not re.fullmatch(r"\d+\.\d+", field.input_value()):      # shown as a date: switch to seconds
        field.hover()
        page.get_by_test_id("playback-time-display-toggle-button").click()
        page.get_by_test_id("playback-time-display-option-SEC").click()
        page.wait_for_timeout(300)
    for _ in range(5):                   # the field can miss a fill while the app is still starting up
        field.click()
        field.fill(f"{seconds:.3f}")
        field.press("Enter")
        field.evaluate("e => e.blur()")
        page.wait_for_timeout(700)
        shown = field.input_value()
        if abs(float(shown) - seconds) < 1e-6:
            return
    raise AssertionError(f"asked for {seconds} s, the app shows {shown}")


def _panel_log(page, panel) -> list[str]:
    """The panel's own log entries (its 'Show logs' button is disabled when there are none)."""
    panel.hover()
    button = panel.get_by_role("button", name=re.compile(r"^Show logs"))
    if not (button.count() and button.is_enabled()):
        return []
    button.click()
    page.wait_for_timeout(500)
    entries = [x for x in panel.inner_text().splitlines() if re.match(r"\[[A-Z]+\] ", x)]   # "[INFO] text"
    panel.get_by_role("button", name="Hide logs").click()
    return entries


def _alerts(page) -> list[str]:
    """The app's Alerts sidebar, one line a line (its tab and heading names dropped)."""
    sidebar = page.get_by_test_id("sidebar-left")
    if not (sidebar.count() and sidebar.is_visible()):
        page.get_by_test_id("left-sidebar-button").click()
    page.get_by_test_id("alerts-left").click()
    page.wait_for_timeout(800)
    chrome = {"Panel", "Topics", "Alerts", "Layouts", "No alerts found"}    # the last: the empty sidebar
    return [x for x in sidebar.inner_text().splitlines()
            if x.strip() and x not in chrome and not re.fullmatch(r"\d+x?", x)]


def _file(pid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", pid)
