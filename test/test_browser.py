"""test/browser.py in a real headless Chromium: a good page passes, and each check fails when it should."""
from __future__ import annotations

import base64
import http.server
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

import browser
from browser import BrowserError, BrowserMissing, Chromium, group_members, load

RED = (255, 0, 0)
RADIUS = 60


def figure_png() -> bytes:
    """A 320x240 figure: a red disk of RADIUS px on white, a black frame, drawn with OpenCV."""
    image = np.full((240, 320, 3), 255, np.uint8)
    cv2.circle(image, (160, 120), RADIUS, RED[::-1], thickness=-1)
    cv2.rectangle(image, (0, 0), (319, 239), (0, 0, 0), thickness=2)
    return cv2.imencode(".png", image)[1].tobytes()


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode()


def page(folder: Path, body: str, title: str = "A run", name: str = "index.html") -> Path:
    path = folder / name
    path.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title></head>"
                    f"<body>{body}</body></html>")
    return path


TABLE = ("<table border='1'><tr><th>law</th><th>iterations</th></tr>"
         "<tr><td>task_function</td><td>110</td></tr><tr><td>screw</td><td>27</td></tr></table>")
SVG = ("<svg xmlns='http://www.w3.org/2000/svg' width='200' height='100'>"
       "<rect width='200' height='100' fill='#2060c0'/></svg>")


@pytest.fixture(scope="module")
def chromium():
    browser.chromium_or_skip()
    with Chromium() as shared:
        yield shared


def red_pixels(screenshot: np.ndarray) -> int:
    return int(np.sum(np.all(np.abs(screenshot.astype(int) - RED) <= 8, axis=-1)))


def test_a_self_contained_page_loads_with_every_image_and_no_error(tmp_path):
    browser.chromium_or_skip()
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "beside.png").write_bytes(figure_png())
    (tmp_path / "figures" / "beside.svg").write_text(SVG)
    path = page(tmp_path, "<h1>Report of a run</h1>" + TABLE
                + f"<img src='{data_uri(figure_png())}' alt='embedded'>"
                + "<img src='figures/beside.png' alt='beside'><img src='figures/beside.svg'>"
                + "<script>document.title += ' (scripted)'; console.log('a log is no error');</script>")
    check = load(path, timeout=60)
    assert check.problems() == []
    assert check.errors == [] and check.failed_requests == []
    assert check.title == "A run (scripted)"
    assert check.text.splitlines()[0] == "Report of a run"
    assert "task_function\t110" in check.text and "screw\t27" in check.text
    assert [(i.src[:22] if i.src.startswith("data:") else Path(i.src).name, i.natural_width,
             i.natural_height) for i in check.images] == [
        ("data:image/png;base64,", 320, 240), ("beside.png", 320, 240), ("beside.svg", 200, 100)]
    assert all(image.loaded for image in check.images)
    assert {Path(r.url).name for r in check.requests if r.url.startswith("file:")} == {
        "index.html", "beside.png", "beside.svg"}
    # the pixels are the page's: two red disks drawn at scale 1, the SVG's blue, on a white page
    assert check.screenshot.shape == (browser.WINDOW[1], browser.WINDOW[0], 3)
    assert check.screenshot.dtype == np.uint8
    assert cv2.imdecode(np.frombuffer(check.screenshot_png, np.uint8), cv2.IMREAD_COLOR).shape == \
        check.screenshot.shape
    assert red_pixels(check.screenshot) == pytest.approx(2 * np.pi * RADIUS**2, rel=0.05)
    assert np.sum(np.all(check.screenshot == (0x20, 0x60, 0xc0), axis=-1)) == pytest.approx(
        200 * 100, rel=0.02)
    assert check.background == (255, 255, 255)
    assert not check.blank()


def test_a_missing_image_file_is_a_failed_request_a_logged_error_and_an_unloaded_image(
        chromium, tmp_path):
    check = chromium.load(page(tmp_path, f"<h1>Figures</h1><img src='{data_uri(figure_png())}'>"
                                         "<img src='missing.png'>"))
    assert [image.loaded for image in check.images] == [True, False]
    assert check.broken_images[0].src.endswith("/missing.png")
    assert [(Path(r.url).name, r.error) for r in check.failed_requests] == [
        ("missing.png", "net::ERR_FILE_NOT_FOUND")]
    assert any("ERR_FILE_NOT_FOUND" in e.text and e.source == "network" for e in check.errors)
    problems = check.problems()
    assert any(p.startswith("image not loaded: <img> file://") for p in problems)
    assert any(p.startswith("request failed: file://") for p in problems)


def test_an_image_of_damaged_bytes_is_not_loaded_though_no_request_failed(chromium, tmp_path):
    # a PNG whose header chunk is damaged (a PNG cut short still shows, in part, as in any browser)
    png = figure_png()
    damaged = data_uri(png[:16] + bytes(b ^ 0xFF for b in png[16:33]) + png[33:])
    garbage = data_uri(b"not a png at all")
    check = chromium.load(page(tmp_path, f"<h1>Figures</h1><img src='{damaged}'><img src='{garbage}'>"))
    assert check.failed_requests == []
    assert [image.loaded for image in check.images] == [False, False]
    assert len([p for p in check.problems() if p.startswith("image not loaded")]) == 2


def test_a_missing_object_or_svg_image_is_a_failed_request(chromium, tmp_path):
    check = chromium.load(page(tmp_path, "<h1>Figures</h1>"
                                         "<object data='figure.svg' type='image/svg+xml'></object>"
                                         "<svg width='50' height='50'><image href='gone.png' "
                                         "width='50' height='50'/></svg>"))
    assert [(e.tag, Path(e.src).name) for e in check.embeds] == [("object", "figure.svg")]
    assert set(Path(r.url).name for r in check.failed_requests) == {"figure.svg", "gone.png"}
    assert [(i.tag, Path(i.src).name, i.loaded) for i in check.images] == [("image", "gone.png", False)]


def test_an_svg_image_of_damaged_bytes_is_not_loaded(chromium, tmp_path):
    # as matplotlib's SVG embeds a raster: an <image> with a data: URL
    (tmp_path / "figure.png").write_bytes(figure_png())
    check = chromium.load(page(tmp_path, "<h1>Figures</h1><svg width='640' height='240'>"
                                         f"<image href='{data_uri(figure_png())}' width='320'/>"
                                         f"<image x='320' href='{data_uri(b'junk')}' width='320'/>"
                                         "<image y='240' xlink:href='figure.png' width='320'/></svg>"))
    assert [(i.tag, i.loaded, i.natural_width) for i in check.images] == [
        ("image", True, 320), ("image", False, 0), ("image", True, 320)]
    assert check.failed_requests == []


@pytest.mark.parametrize("script, source, text", [
    ("console.error('the figure', 3, 'is missing')", "console", "the figure 3 is missing"),
    ("console.assert(1 === 2, 'one is two')", "console", "one is two"),
    ("throw new Error('no data for fig. 9')", "exception", "Error: no data for fig. 9"),
    ("undefinedFunction()", "exception", "ReferenceError: undefinedFunction is not defined"),
    ("Promise.reject(new Error('late'))", "exception", "Error: late"),
    ("setTimeout(() => { throw new Error('after a while') }, 0)", "exception", "Error: after a while"),
])
def test_a_script_that_logs_an_error_or_throws_is_an_error(chromium, tmp_path, script, source, text):
    check = chromium.load(page(tmp_path, f"<h1>Report</h1><script>{script}</script>"))
    assert [(e.source, e.text.splitlines()[0]) for e in check.errors] == [(source, text)]
    assert check.problems() == [str(check.errors[0])]


def test_a_warning_is_reported_but_is_no_problem(chromium, tmp_path):
    check = chromium.load(page(tmp_path, "<h1>Report</h1><script>console.warn('slow run')</script>"))
    assert [(w.source, w.text) for w in check.warnings] == [("console", "slow run")]
    assert check.problems() == []


@pytest.mark.parametrize("reference", [
    "<img src='http://example.com/figure.png'>",
    "<script src='https://cdn.example.org/plotly.min.js'></script>",
    "<link rel='stylesheet' href='http://93.184.215.14/style.css'>",
    "<img src='//example.com/protocol-relative.png'>",  # file://example.com/... from a file
])
def test_a_page_that_asks_the_network_for_anything_fails(chromium, tmp_path, reference):
    check = chromium.load(page(tmp_path, f"<h1>Report</h1>{reference}"), timeout=30)
    [request] = check.failed_requests
    assert "example" in request.url or "93.184" in request.url
    assert not request.local
    assert request.error  # it did not load: the browser has no network
    assert f"request failed: {request}" in check.problems()


def test_the_browser_reaches_no_server_not_even_one_on_this_host(chromium, tmp_path):
    asked = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            asked.append(self.path)
            self.send_response(200)
            self.send_header("Content-Type", "image/png")
            self.end_headers()
            self.wfile.write(figure_png())

        def log_message(self, *args):
            pass

    with http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler) as server:
        threading.Thread(target=server.serve_forever, daemon=True).start()
        port = server.server_address[1]
        check = chromium.load(page(tmp_path, f"<h1>Report</h1><img src='http://127.0.0.1:{port}/a.png'>"
                                             f"<img src='http://localhost:{port}/b.png'>"))
        server.shutdown()
    assert asked == []
    assert [image.loaded for image in check.images] == [False, False]
    assert len(check.failed_requests) == 2


def test_a_file_outside_the_pages_folder_is_not_self_contained(chromium, tmp_path):
    (tmp_path / "outside.png").write_bytes(figure_png())
    (tmp_path / "report").mkdir()
    check = chromium.load(page(tmp_path / "report", "<h1>Report</h1><img src='../outside.png'>"))
    assert [image.loaded for image in check.images] == [True]  # it loads here, not once moved
    assert [(Path(r.url).name, r.local, r.error) for r in check.failed_requests] == [
        ("outside.png", False, "")]


@pytest.mark.parametrize("body", ["", "<div style='height: 3000px'></div>",
                                  "<style>body { background: #123456 }</style>",
                                  "<p style='color: white'>white on white</p>"])
def test_a_blank_page_is_blank(chromium, tmp_path, body):
    check = chromium.load(page(tmp_path, body))
    assert check.blank() and check.ink < 1e-4
    assert check.problems()[-1].startswith("blank screenshot")


@pytest.mark.parametrize("body", ["<h1>Run</h1>",
                                  "<div style='background: #c00000; width: 40px; height: 40px'></div>"])
def test_a_page_of_one_short_heading_or_one_small_square_is_not_blank(chromium, tmp_path, body):
    check = chromium.load(page(tmp_path, body))
    assert not check.blank() and check.problems() == []


def test_an_image_far_below_the_window_and_lazy_is_checked_too(chromium, tmp_path):
    check = chromium.load(page(tmp_path, "<h1>Report</h1><div style='height: 6000px'></div>"
                                         f"<img loading='lazy' src='{data_uri(figure_png())}'>"
                                         "<img loading='lazy' src='missing-below.png'>"))
    assert [image.loaded for image in check.images] == [True, False]
    assert red_pixels(check.screenshot) == 0  # not in the window's screenshot
    full = chromium.load(check.url.removeprefix("file://"), full_page=True)
    assert full.screenshot.shape[0] > 6000
    assert red_pixels(full.screenshot) == pytest.approx(np.pi * RADIUS**2, rel=0.05)


def test_a_page_that_never_finishes_loading_times_out_and_the_browser_is_killed(tmp_path):
    browser.chromium_or_skip()
    path = page(tmp_path, "<h1>Stuck</h1><script>while (true) {}</script>")
    with pytest.raises(BrowserError, match="did not answer in time"):
        with Chromium() as stuck:
            pgid = stuck.pid
            profile = Path(stuck.profile)
            assert len(group_members(pgid)) > 1  # the browser and its helper processes
            stuck.load(path, timeout=1.5)
    assert group_members(pgid) == []
    assert not profile.exists()


def test_a_shared_browser_starts_again_after_a_load_that_timed_out(tmp_path):
    browser.chromium_or_skip()
    with Chromium() as shared:
        first = shared.pid
        with pytest.raises(BrowserError, match="did not answer in time"):
            shared.load(page(tmp_path, "<script>while (true) {}</script>", name="stuck.html"),
                        timeout=1.5)
        assert shared.pid is None and group_members(first) == []
        assert shared.load(page(tmp_path, "<h1>Run</h1>")).problems() == []
        assert shared.pid not in (None, first)


def test_a_browser_closed_normally_leaves_no_process_and_no_profile(tmp_path):
    browser.chromium_or_skip()
    with Chromium() as closing:
        pgid, profile = closing.pid, Path(closing.profile)
        closing.load(page(tmp_path, "<h1>Run</h1>"))
    assert group_members(pgid) == [] and not profile.exists()


def test_no_page_is_a_clear_error(chromium, tmp_path):
    with pytest.raises(FileNotFoundError, match="no page to open"):
        chromium.load(tmp_path / "index.html")


def test_no_chromium_is_a_clear_error_a_skip_or_a_failure_when_required(monkeypatch, tmp_path):
    monkeypatch.setenv("CHROMIUM", str(tmp_path / "no-such-chromium"))
    with pytest.raises(BrowserMissing, match="no Chromium to open pages in: CHROMIUM=.* is not an "
                                             "executable .Debian: apt-get install chromium."):
        load(page(tmp_path, "<h1>Run</h1>"))
    monkeypatch.delenv(browser.REQUIRE_ENV, raising=False)
    with pytest.raises(pytest.skip.Exception, match="no Chromium"):
        browser.chromium_or_skip()
    monkeypatch.setenv(browser.REQUIRE_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match="no Chromium.*PBVS_REQUIRE_BROWSER=1"):
        browser.chromium_or_skip()


def test_chromium_is_found_by_name_on_path(monkeypatch, tmp_path):
    fake = tmp_path / "chromium-browser"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    monkeypatch.delenv("CHROMIUM", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    assert browser.find_chromium() == str(fake)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert browser.find_chromium() is None


def test_a_link_to_a_missing_report_or_anchor_is_a_problem(chromium, tmp_path):
    (tmp_path / "runs" / "screw-10").mkdir(parents=True)
    (tmp_path / "runs" / "screw-10" / "index.html").write_text("<h1>screw</h1>")
    check = chromium.load(page(tmp_path, "<h1 id='top'>Study</h1>"
                                         "<a href='runs/screw-10/index.html'>screw 10</a>"
                                         "<a href='runs/screw-15/index.html'>screw 15</a>"
                                         "<a href='#top'>top</a> <a href='#fig-9'>fig. 9</a>"
                                         "<a href='https://doi.org/10.1109/70.508440'>paper</a>"))
    assert [(link.href.rsplit("/", 2)[-2:], link.missing) for link in check.links] == [
        (["screw-10", "index.html"], False), (["screw-15", "index.html"], True),
        ([tmp_path.name, "index.html#top"], False), ([tmp_path.name, "index.html#fig-9"], True),
        (["10.1109", "70.508440"], False)]
    assert [p for p in check.problems() if p.startswith("link to nothing")] == [
        f"link to nothing: {(tmp_path / 'runs/screw-15/index.html').as_uri()}",
        f"link to nothing: {(tmp_path / 'index.html').as_uri()}#fig-9"]
    assert check.failed_requests == []  # a link is not a request: the paper's DOI is no problem


def test_a_chromium_that_dies_at_start_is_a_clear_error_with_its_last_words(tmp_path):
    broken = tmp_path / "chromium"
    broken.write_text("#!/bin/sh\necho 'error while loading shared libraries: libnss3.so' >&2\nexit 127\n")
    broken.chmod(0o755)
    with pytest.raises(BrowserError, match=r"closed its DevTools pipe.*\n.*libnss3\.so"):
        with Chromium(str(broken)):
            pass
    not_executable = tmp_path / "chromium.txt"
    not_executable.write_text("not a program")
    not_executable.chmod(0o755)
    with pytest.raises(BrowserError, match="cannot start Chromium"):
        with Chromium(str(not_executable)):
            pass
