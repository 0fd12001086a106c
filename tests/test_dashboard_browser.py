"""The dashboard in a real headless browser: Debian's Chromium, driven by Playwright, on the
page of a time-scaled maggied. The drives move on the page; its E-STOP stops the robot (the
service's own status says so) and its Release releases it; an e-stop from the console shows
on the page; without the token the page is refused, and a command without the CSRF token.

``.ci/run`` installs Chromium (``apt-get install chromium``); elsewhere the test is skipped
with the reason when it is not installed. With ``MAGGIE_DASHBOARD_SCREENSHOT=FILE`` set the
test saves the page as FILE (the README's ``docs/dashboard.png``; model-based, whose page
shows the model's estimates too).
"""

from __future__ import annotations

import os
import shutil

import pytest

from maggie_hw.service.doors.control_client import request
from maggie_hw.service.doors.estop import estop_socket_path, send_estop

from service_helpers import Daemon, wait_until, write_config

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--no-first-run", "--disable-quic"]
SHOT = os.environ.get("MAGGIE_DASHBOARD_SCREENSHOT")

if not os.path.exists(CHROMIUM):
    if os.environ.get("CI"):
        pytest.fail(f"{CHROMIUM}: no Chromium; .ci/run installs it (apt-get install chromium)",
                    pytrace=False)
    pytest.skip("no Chromium here (apt-get install chromium)", allow_module_level=True)
playwright = pytest.importorskip("playwright.sync_api")
# ceilings for a machine kept busy, never windows the test depends on
playwright.expect.set_options(timeout=60_000)


def robot_state(sock) -> dict:
    return request(sock, {"cmd": "status"})["status"]


def test_the_page_shows_the_robot_and_its_e_stop_stops_it(tmp_path):
    policy = '"model-based"' if SHOT else '"oql"'
    config = write_config(tmp_path, time_scale="200", policy=policy)
    config.write_text(config.read_text() + '[maggied.dashboard]\naddress = "127.0.0.1:0"\n')
    sock = tmp_path / "ctl.sock"
    d = Daemon(config)
    try:
        d.wait_for("maggied: ready")
        dash = request(sock, {"cmd": "dashboard"})["dashboard"]
        url = dash["url"]
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            try:
                # without the token: refused, and no command gets through
                stranger = browser.new_page()
                assert stranger.goto(url).status == 401
                assert stranger.request.post(url + "api/estop").status == 401

                page = browser.new_page(viewport={"width": 1100, "height": 900})
                page.set_default_timeout(60_000)
                page.goto(f"{url}#token={dash['operator']}")
                state = page.locator("#state")
                playwright.expect(state).to_have_text("running")
                assert page.url == url                    # the token left the address bar
                drives = page.locator("#drives")
                first = drives.inner_text()
                page.wait_for_function("t => document.querySelector('#drives').innerText !== t", arg=first)

                # a command without the CSRF token, from the page's own session: refused
                assert page.request.post(url + "api/estop", data="{}").status == 403
                assert not robot_state(sock)["estop"]

                # a page on another port of this host sets this page's cookie: its E-STOP works
                port = url.rstrip("/").rsplit(":", 1)[1]
                page.context.add_cookies([{"name": f"maggie_dashboard_{port}", "value": "junk",
                                           "domain": "127.0.0.1", "path": "/"}])
                page.click("#estop")
                playwright.expect(state).to_have_text("estop")
                playwright.expect(page.locator("#estop-banner")).to_be_visible()
                assert wait_until(lambda: robot_state(sock)["state"] == "estop")
                assert robot_state(sock)["estop"] is True
                page.click("button[data-cmd=release]")
                assert wait_until(lambda: not robot_state(sock)["estop"])
                playwright.expect(page.locator("#estop-banner")).to_be_hidden()

                # an e-stop from anyone else shows on the page
                assert send_estop(estop_socket_path(sock))["ok"]
                playwright.expect(page.locator("#estop-banner")).to_be_visible()
                page.click("button[data-cmd=release]")
                assert wait_until(lambda: not robot_state(sock)["estop"])
                playwright.expect(state).not_to_have_text("estop")

                # a viewer watches and cannot command
                viewer = browser.new_page()
                viewer.goto(f"{url}#token={dash['viewer']}")
                playwright.expect(viewer.locator("#footer")).to_contain_text("viewer")
                assert viewer.locator("#estop").is_disabled()

                # a phone-sized screen: everything fits its width, the e-stop is on screen
                phone = browser.new_page(viewport={"width": 390, "height": 844})
                phone.goto(f"{url}#token={dash['operator']}")
                playwright.expect(phone.locator("#state")).not_to_have_text("connecting…")
                assert phone.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
                box = phone.locator("#estop").bounding_box()
                assert box is not None and box["x"] + box["width"] <= 390 and box["y"] < 844

                if SHOT:
                    page.wait_for_function("() => document.querySelectorAll('#estimates tr').length > 1")
                    page.screenshot(path=SHOT, full_page=True)
            finally:
                browser.close()
    finally:
        assert d.terminate() == 0


def test_the_page_comes_back_after_a_refusal_and_fails_loudly_when_the_robot_is_gone():
    """With every stream slot taken the page tried once, said "retrying" and stayed blank; with
    the service down its E-STOP said "TypeError: Failed to fetch" in small grey text over the
    stale values, and "connection lost" wore the e-stop's red. Now: it reconnects with backoff,
    greys what it shows with its age, and a command that fails is a banner; E-STOP stays on
    screen, large and apart from Release."""
    import http.client
    import threading

    from maggie_hw.service.config import Address
    from maggie_hw.service.doors.dashboard import COOKIE, Dashboard
    from maggie_hw.service.doors.tokens import Tokens

    op, vw = "o" * 43, "v" * 43
    lock = threading.Lock()
    said = []

    class Robot:
        def status(self) -> dict:
            return {"state": "running", "robot_s": 100.0, "wellbeing": 15.0, "secure": 12.0,
                    "estop": False, "phase": "explore", "updates": 3, "drives": {"boredom": 1.0}}

        def command(self, req: dict) -> dict:
            with lock:
                said.append(req["cmd"])
            return {"ok": True}

        def estop(self, by: str) -> dict:
            return self.command({"cmd": "estop"})

    dash = Dashboard(Address("127.0.0.1", 0), Tokens(op, vw), Robot(), {"scenario": "lab"}, max_viewers=1)
    dash.start_serving()
    port = int(dash.url.rstrip("/").rsplit(":", 1)[1])
    held = http.client.HTTPConnection("127.0.0.1", port, timeout=30)     # the only slot, taken
    held.request("GET", "/api/stream", headers={"Cookie": f"{COOKIE}_{port}={vw}"})
    assert held.getresponse().status == 200
    stopped = False
    try:
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            try:
                page = browser.new_page(viewport={"width": 390, "height": 844})
                page.goto(f"{dash.url}#token={op}")
                connection = page.locator("#connection")
                playwright.expect(connection).to_contain_text("connection lost")
                colour = "e => getComputedStyle(e).backgroundColor"
                assert page.locator("#state").evaluate(colour) != page.locator("#estop").evaluate(colour)
                held.close()                                              # the slot frees
                playwright.expect(page.locator("#state")).to_have_text("running")
                playwright.expect(connection).to_be_hidden()

                # on a phone, scrolled to the bottom: E-STOP on screen, a thumb's size, not by Release
                page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
                stop = page.locator("#estop").bounding_box()
                release = page.locator("button[data-cmd=release]").bounding_box()
                assert stop is not None and stop["y"] >= 0 and stop["y"] + stop["height"] <= 844
                assert stop["height"] >= 48 and stop["width"] >= 160
                assert release is None or release["y"] >= stop["y"] + stop["height"] + 8 or \
                    release["y"] + release["height"] <= stop["y"] - 8

                page.evaluate("window.scrollTo(0, 0)")
                dash.stop_serving()                                       # the robot is gone
                stopped = True
                playwright.expect(connection).to_contain_text("connection lost")
                playwright.expect(connection).to_contain_text("s old")
                assert page.evaluate("document.body.classList.contains('stale')")
                page.click("#estop")
                alert = page.locator("#alert")
                playwright.expect(alert).to_be_visible()
                playwright.expect(alert).to_contain_text("E-STOP FAILED")
            finally:
                browser.close()
    finally:
        held.close()
        if not stopped:
            dash.stop_serving()
