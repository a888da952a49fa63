"""The live page in Debian's Chromium (headless, driven by playwright; no browser download).

One daemon (the whole rig simulated) serves the module. Every wait is on a page
condition; every request the page makes is checked to stay on the daemon.
"""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from tests.test_service_http import OPERATOR, VIEWER, running_daemon

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]
TIMEOUT_MS = 120_000

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                                     "(pip install -e '.[dev]')")
if not CHROMIUM.exists():
    pytest.skip(f"Debian's chromium is not installed ({CHROMIUM} missing; .ci/run installs it "
                "with apt-get install chromium)", allow_module_level=True)


@pytest.fixture(scope="module")
def daemon(station, tmp_path_factory):
    with running_daemon(station, tmp_path_factory.mktemp("page")) as (_, rig, base):
        yield rig, f"{base}/"


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield chromium
        chromium.close()


class Page:
    """A tab on the daemon that records every request leaving it (and blocks them)."""

    def __init__(self, browser, base: str, token: str) -> None:
        self.base = base
        self.outside: list[str] = []
        self.errors: list[str] = []
        self.context = browser.new_context(viewport={"width": 1320, "height": 1400})
        self.context.route("**/*", self._route)
        self.page = self.context.new_page()
        self.page.set_default_timeout(TIMEOUT_MS)
        self.page.on("pageerror", lambda error: self.errors.append(str(error)))
        self.page.goto(f"{base}?token={token}")

    def _route(self, route) -> None:
        url = route.request.url
        if url.startswith(self.base) or url.startswith("data:"):
            route.continue_()
        else:
            self.outside.append(url)
            route.abort()

    def close(self) -> None:
        self.context.close()


def coloured_pixels(png: bytes) -> int:
    """Pixels in a camera colour (saturated): axes, grid and the nominal curve are grey."""
    from matplotlib import image

    rgb = image.imread(io.BytesIO(png), format="png")[..., :3]
    return int(((rgb.max(axis=2) - rgb.min(axis=2)) > 0.3).sum())


def test_a_viewer_sees_the_rig_and_no_control_acts(daemon, browser):
    rig, base = daemon
    tab = Page(browser, base, VIEWER)
    page = tab.page
    try:
        page.wait_for_selector("#cams tbody tr[data-camera=middle]")
        page.wait_for_function("document.querySelector('#control-note').textContent.includes('read-only')")
        buttons = page.locator("button.op")
        assert buttons.count() == 5
        assert all(buttons.nth(i).is_disabled() for i in range(buttons.count()))
        # Even asked by the page's own code (as a page edited in the browser would), the
        # daemon refuses the viewer, and the page says so.
        for action in ("'arm', armWindow(), 'arm'", "'fire', undefined, 'fire'",
                       "'sync-check', undefined, 'sync check'", "'disarm', undefined, 'disarm'"):
            page.evaluate(f"act('POST', {action})")
            assert "403" in page.text_content("#refusal") and page.is_visible("#refusal")
        assert rig.machine.state.value == "idle"
        assert tab.outside == [] and tab.errors == []
    finally:
        tab.close()


def test_a_refusal_is_shown_with_its_reasons(daemon, browser):
    rig, base = daemon
    tab = Page(browser, base, OPERATOR)
    page = tab.page
    try:
        page.wait_for_function("document.querySelector('#control-note').textContent.includes('operator')")
        page.evaluate("act('POST', 'fire', undefined, 'fire')")  # idle: nothing to fire
        text = page.text_content("#refusal")
        assert "refused (409)" in text and "not armed" in text
        assert rig.machine.state.value == "idle"
    finally:
        tab.close()


def test_an_operator_arms_and_fires_and_sees_the_shot_and_its_result(daemon, browser, tmp_path):
    rig, base = daemon
    tab = Page(browser, base, OPERATOR)
    page = tab.page
    try:
        page.wait_for_selector("#cams tbody tr[data-camera=middle]")
        page.wait_for_function("!document.getElementById('arm').disabled")
        page.fill("#arm-label", "browser")
        page.fill("#arm-pre", "10")
        page.fill("#arm-post", "32")
        page.click("#arm")
        page.wait_for_selector("#confirm:not([hidden])")
        assert rig.machine.state.value == "idle"  # nothing before the confirmation
        page.click("#confirm-yes")
        page.wait_for_selector("#state.armed")
        page.wait_for_function("!document.getElementById('fire').disabled")
        page.click("#fire")
        page.wait_for_function("Number(document.getElementById('plot-shot').dataset.points) > 50")
        shot_id = page.text_content("#plot-shot").split()[0]
        assert shot_id.endswith("browser")
        page.wait_for_selector("#result-section[data-ready=offline]")
        assert page.text_content("#result-shot").startswith(shot_id)
        rows = page.locator("#table2 tbody tr")
        assert rows.count() == 3
        for i in range(3):
            cells = rows.nth(i).locator("td").all_text_contents()
            assert float(cells[1]) > 300  # the offline median velocity, m/s
        assert page.locator("#table3 tbody tr").count() == 3
        assert "kg TNT" in page.text_content("#combined")
        page.wait_for_selector(f"#shots tbody tr >> text={shot_id}")
        page.screenshot(path=str(tmp_path / "page.png"), full_page=True)
        for canvas in ("#plot-r", "#plot-v"):
            png = page.locator(canvas).screenshot()
            (tmp_path / f"{canvas[1:]}.png").write_bytes(png)
            assert coloured_pixels(png) > 100, canvas
        assert tab.outside == [] and tab.errors == []
    finally:
        tab.close()


def test_a_client_that_joins_late_gets_the_whole_shot(daemon, browser):
    rig, base = daemon
    tracks = rig.extractor.tracks()
    if tracks is None or not tracks.cameras:
        pytest.skip("runs after the operator's shot")
    expected = sum(len(s.t_us) for sectors in tracks.cameras.values() for s in sectors)
    tab = Page(browser, base, VIEWER)
    try:
        tab.page.wait_for_function(
            f"Number(document.getElementById('plot-shot').dataset.points) === {expected}")
        tab.page.wait_for_selector("#result-section[data-ready=offline]")
    finally:
        tab.close()


def test_the_api_docs_load_without_the_internet(daemon, browser):
    _, base = daemon
    tab = Page(browser, base, VIEWER)
    try:
        tab.page.goto(f"{base}docs")
        tab.page.wait_for_selector(".swagger-ui .information-container")
        tab.page.get_by_text("/api/v1/arm", exact=True).first.wait_for()
        assert tab.outside == []
    finally:
        tab.close()

