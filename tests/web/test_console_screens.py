"""The operator console as operators use it (issue: console and study screens): the
effective θ in manual mode, the study-session notice, the layout at laptop and tablet
sizes, the emergency stop, the shortcut overlay, the autonomy log, the 3-D view's
presets, plain words instead of server jargon, and the favicon."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.server.auth.helpers import browser_login, login_token
from tests.web.study_app import sign_in, study_served
from tests.web.test_console_page import (
    TIMEOUT_MS,
    Served,
    _served,
    deg,
    open_console,
    tid,
    wait_samples,
)

pytestmark = pytest.mark.e2e

LAPTOP = {"width": 1280, "height": 720}
TABLET = {"width": 768, "height": 1024}

#: The operator's controls and the arm's state: visible without scrolling.
OPERATOR_VIEW = (
    "estop",
    "autonomy-state",
    "autonomy-detail",
    "gripper-state",
    "wrist-gauge",
    "wrist-commanded",
    "wrist-actual",
    "btn-left",
    "btn-gripper",
    "btn-right",
    "mode-shared",
    "mode-manual",
    "theta-slider",
    "theta-input",
    "suspend-input",
    "model-select",
)


@pytest.fixture()
def served(web_dist: Path, tmp_path: Path) -> Iterator[Served]:
    with _served(web_dist, tmp_path) as s:
        yield s


@pytest.fixture()
def base_url(served: Served, page: Any) -> str:
    """The console's URL; ``page`` is logged in as an operator."""
    browser_login(page, served.url, served.token)
    return served.url


@pytest.fixture()
def sized(browser: Any) -> Iterator[Any]:
    """A factory of pages with a given viewport; all closed afterwards."""
    contexts: list[Any] = []

    def make(viewport: dict[str, int]) -> Any:
        ctx = browser.new_context(viewport=viewport, device_scale_factor=1)
        contexts.append(ctx)
        return ctx.new_page()

    yield make
    for c in contexts:
        c.close()


def in_view(page: Any, testid: str) -> tuple[bool, dict[str, float]]:
    """Whether the element is inside the viewport as it is (no scrolling)."""
    loc = tid(page, testid)
    if loc.count() == 0:
        return False, {}
    box = loc.bounding_box()
    vp = page.viewport_size
    ok = (
        box is not None
        and box["width"] > 0
        and box["x"] >= 0
        and box["y"] >= 0
        and box["x"] + box["width"] <= vp["width"]
        and box["y"] + box["height"] <= vp["height"]
    )
    return ok, box or {}


def test_manual_mode_shows_the_effective_theta_and_that_autonomy_is_off(
    page: Any, base_url: str, served: Served
) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    expect(tid(page, "predicted-prob")).to_have_attribute(
        "data-confident", "true", timeout=TIMEOUT_MS
    )
    tid(page, "mode-manual").click()
    # The loop uses θ = 1: the page says so, and the confident-green p̂ goes grey.
    expect(tid(page, "value-theta")).to_have_text("1.000", timeout=TIMEOUT_MS)
    expect(tid(page, "value-theta")).to_have_attribute("data-effective", "1.000")
    expect(tid(page, "value-theta-note")).to_have_text("manual mode: autonomy off")
    expect(tid(page, "autonomy-state")).to_have_text("Off")
    expect(tid(page, "autonomy-state")).to_have_attribute("data-off", "true")
    expect(tid(page, "autonomy-detail")).to_contain_text("autonomy never moves the wrist")
    expect(tid(page, "predicted-prob")).to_have_attribute("data-confident", "false")
    expect(tid(page, "predicted-prob-label")).to_have_text("calibrated p̂ · autonomy off")
    expect(tid(page, "effective-theta")).to_contain_text("effective θ = 1, autonomy off")
    expect(tid(page, "effective-theta")).to_have_attribute("data-off", "true")
    # The operator's θ is kept for shared mode.
    expect(tid(page, "theta-input")).to_have_value("0.500")
    assert served.console.get_settings().threshold == pytest.approx(0.5)
    tid(page, "mode-shared").click()
    expect(tid(page, "value-theta")).to_have_text("0.500", timeout=TIMEOUT_MS)
    expect(tid(page, "autonomy-state")).to_have_attribute("data-off", "false")
    expect(tid(page, "effective-theta")).to_contain_text("θ = 0.500")


def test_the_console_says_a_study_session_runs_and_which_mode_it_set(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    with study_served(web_dist, tmp_path / "console.db") as study:
        api = study.api()
        pid = api.post("/api/participants", json={"code": "P01"}).json()["id"]
        sign_in(page, study.url, "clara", "/")
        open_console(page, study.url)
        banner = tid(page, "study-banner")
        expect(banner).to_be_hidden()
        s = api.post("/api/sessions", json={"participant_id": pid}).json()
        mode = s["mode"]
        expect(banner).to_have_attribute("data-state", "running", timeout=TIMEOUT_MS)
        expect(banner).to_have_attribute("data-mode", mode)
        expect(tid(page, "study-banner-text")).to_contain_text(f"P01 · #1 · {mode} control")
        expect(tid(page, "study-banner-text")).to_contain_text(f"set the console to {mode} mode")
        expect(tid(page, f"mode-{mode}")).to_have_attribute("aria-checked", "true")
        # Mode, θ and model are the session's protocol: locked while it runs, and the
        # server refuses a change that comes anyway (docs/study.md).
        other = "shared" if mode == "manual" else "manual"
        expect(tid(page, "settings-lock")).to_be_visible(timeout=TIMEOUT_MS)
        for name in (f"mode-{other}", "theta-slider", "theta-input", "model-select"):
            expect(tid(page, name)).to_be_disabled()
        expect(tid(page, f"mode-{other}")).to_have_attribute(
            "title", re.compile("stop the session to change them")
        )
        r = api.put("/api/settings", json={"mode": other})
        assert r.status_code == 409 and "is running" in r.json()["detail"]
        for _ in range(6):
            api.post(f"/api/sessions/{s['id']}/mark")
        api.post(f"/api/sessions/{s['id']}/stop")
        # After the session the console stays in the session's mode: the page says so.
        expect(banner).to_have_attribute("data-state", "ended", timeout=TIMEOUT_MS)
        expect(tid(page, "study-banner-text")).to_contain_text(
            f"stays in {mode} mode (set by the session)"
        )
        expect(tid(page, "settings-lock")).to_be_hidden(timeout=TIMEOUT_MS)
        expect(tid(page, f"mode-{other}")).to_be_enabled()
        tid(page, f"mode-{other}").click()
        expect(banner).to_be_hidden(timeout=TIMEOUT_MS)


def _served_page(sized: Any, viewport: dict[str, int], served: Served) -> Any:
    page = sized(viewport)
    browser_login(page, served.url, served.token)
    open_console(page, served.url)
    wait_samples(page, 5)
    return page


def test_operator_controls_and_arm_state_fit_a_1280x720_laptop(
    sized: Any, served: Served, artifacts: Path
) -> None:
    from playwright.sync_api import expect

    page = _served_page(sized, LAPTOP, served)
    page.screenshot(path=str(artifacts / "console-1280x720.png"))
    assert page.evaluate("window.scrollY") == 0
    outside = {t: box for t in OPERATOR_VIEW for ok, box in [in_view(page, t)] if not ok}
    assert outside == {}, f"below the fold or off screen at 1280×720: {outside}"
    # With the emergency-stop banner (a banner pushes the panels down) they still fit,
    # Re-arm included.
    tid(page, "estop").click()
    expect(tid(page, "estop-banner")).to_be_visible(timeout=TIMEOUT_MS)
    outside = {
        t: box for t in (*OPERATOR_VIEW, "rearm") for ok, box in [in_view(page, t)] if not ok
    }
    assert outside == {}, f"with the banner, off screen at 1280×720: {outside}"
    page.screenshot(path=str(artifacts / "console-1280x720-estop.png"))


def _degraded_health(route: Any) -> None:
    """A route handler: the server's health answer, degraded by a slow loop (the longest
    health line the console shows, on a line of its own under the connection pills)."""
    import json

    body = route.fetch().json()
    body["status"] = "degraded"
    body["warnings"] = [
        "control loop at 21.0 Hz, below 27.0 Hz (90% of 30 Hz)",
        "30% of recent ticks overran their period (more than 10%)",
    ]
    route.fulfill(status=200, content_type="application/json", body=json.dumps(body))


def test_a_running_study_session_leaves_the_controls_on_a_1280x720_screen(
    sized: Any, web_dist: Path, tmp_path: Path, artifacts: Path
) -> None:
    """The study banner under the top bar pushes the panels down: the operator's controls
    and the recording-status line under them still fit a 1280×720 laptop. On a busy
    laptop the degraded health line makes the top bar a line taller too; that worst
    case is the one checked, whatever the machine running the test is doing."""
    from playwright.sync_api import expect

    with study_served(web_dist, tmp_path / "console.db") as study:
        api = study.api()
        pid = api.post("/api/participants", json={"code": "P01"}).json()["id"]
        page = sized(LAPTOP)
        page.route("**/api/health", _degraded_health)
        sign_in(page, study.url, "clara", "/")
        open_console(page, study.url)
        api.post("/api/sessions", json={"participant_id": pid})
        expect(tid(page, "study-banner")).to_have_attribute(
            "data-state", "running", timeout=TIMEOUT_MS
        )
        expect(tid(page, "record-status")).not_to_be_empty(timeout=TIMEOUT_MS)
        expect(tid(page, "health")).to_have_attribute("data-status", "degraded")
        page.screenshot(path=str(artifacts / "console-1280x720-study.png"))
        assert page.evaluate("window.scrollY") == 0
        wanted = (*OPERATOR_VIEW, "study-banner", "record-toggle", "record-status")
        outside = {t: box for t in wanted for ok, box in [in_view(page, t)] if not ok}
        assert outside == {}, f"with the study banner, off screen at 1280×720: {outside}"
        # The texts in that column that grow with what happens (autonomy's reason, the
        # held keys, a refusal, the recording's file) are held to their lines: the
        # longest of each, set and measured in one script, moves nothing.
        moved = page.evaluate(
            """(ids) => {
                const q = (t) => document.querySelector(`[data-testid=${t}]`);
                const bottoms = () => ids.map((t) => q(t).getBoundingClientRect().bottom);
                const before = bottoms();
                const long = 'a long message that does not fit on one line '.repeat(6);
                for (const t of ['autonomy-detail', 'held-keys', 'settings-status',
                                 'effective-theta', 'record-status']) q(t).textContent = long;
                const after = bottoms();
                return ids.filter((t, i) => after[i] !== before[i]);
            }""",
            list(wanted),
        )
        assert moved == [], f"a long text moved {moved}"
        page.unroute_all(behavior="ignoreErrors")  # a poll in flight ends with the page


def test_touch_buttons_are_at_the_top_of_a_768x1024_tablet(
    sized: Any, served: Served, artifacts: Path
) -> None:
    page = _served_page(sized, TABLET, served)
    page.screenshot(path=str(artifacts / "console-768x1024.png"))
    outside = {t: box for t in OPERATOR_VIEW for ok, box in [in_view(page, t)] if not ok}
    assert outside == {}, f"off screen at 768×1024: {outside}"
    for t in ("btn-left", "btn-gripper", "btn-right"):
        box = tid(page, t).bounding_box()
        assert box["height"] >= 48 and box["width"] >= 48, (t, box)  # finger-sized


@pytest.mark.parametrize("viewport", [LAPTOP, TABLET], ids=["1280x720", "768x1024"])
def test_the_3d_view_is_in_view_without_scrolling(
    sized: Any, served: Served, artifacts: Path, viewport: dict[str, int]
) -> None:
    """The 3-D view sits where the operator looks: its whole box and its preset buttons
    inside the window as the page opens, at a laptop's and a tablet's size; and the
    iframe runs below its box by Viser's bottom bar, which the box clips."""
    page = _served_page(sized, viewport, served)
    size = f"{viewport['width']}x{viewport['height']}"
    page.screenshot(path=str(artifacts / f"console-3d-view-{size}.png"))
    assert page.evaluate("window.scrollY") == 0
    for t in ("viser-box", "view-preset-0", "view-preset-3"):
        ok, box = in_view(page, t)
        assert ok, f"{t} off screen at {size}: {box}"
    # Both boxes in one script: a status line above that changes height between two
    # separate reads moves both, and the test compares them with each other.
    box, frame = page.evaluate(
        """['viser-box', 'viser-frame'].map((t) => {
            const r = document.querySelector(`[data-testid=${t}]`).getBoundingClientRect();
            return {x: r.x, y: r.y, width: r.width, height: r.height};
        })"""
    )
    assert box["height"] >= 200 and box["width"] >= 300, box  # a view, not a thumbnail
    assert frame["y"] == box["y"] and frame["height"] >= box["height"] + 90, (frame, box)
    assert (
        page.evaluate(
            "getComputedStyle(document.querySelector('[data-testid=viser-box]')).overflow"
        )
        == "hidden"
    )


def test_emergency_stop_holds_everything_until_rearmed(
    page: Any, base_url: str, served: Served
) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    state = tid(page, "autonomy-state")
    expect(state).to_have_attribute("data-state", "active", timeout=TIMEOUT_MS)
    tid(page, "estop").click()
    expect(tid(page, "estop-banner")).to_be_visible(timeout=TIMEOUT_MS)
    expect(state).to_have_text("Stopped")
    expect(state).to_have_attribute("data-state", "blocked")
    expect(page.locator("body")).to_have_class("estopped")
    assert served.console.unit.estopped
    frozen = deg(page, "wrist-commanded")
    # Keys do nothing and the page says why, each time.
    status = tid(page, "settings-status")
    page.keyboard.down("ArrowRight")
    expect(status).to_contain_text("emergency stop is on", timeout=TIMEOUT_MS)
    expect(status).to_contain_text("press Re-arm")
    expect(status).to_have_attribute("data-count", "1")
    wait_samples(page, 10)
    page.keyboard.up("ArrowRight")
    assert deg(page, "wrist-commanded") == pytest.approx(frozen, abs=1e-6)
    page.keyboard.press("2")  # a number key: refused, and counted as refused again
    expect(status).to_have_attribute("data-count", "2", timeout=TIMEOUT_MS)
    tid(page, "target-btn-0").click()  # no simulated reach either
    expect(status).to_have_attribute("data-count", "3", timeout=TIMEOUT_MS)
    tid(page, "scripted-run").click()
    expect(status).to_have_attribute("data-count", "4", timeout=TIMEOUT_MS)
    expect(status).to_contain_text("emergency stop is on")
    wait_samples(page, 5)
    expect(tid(page, "activity")).to_have_text("")
    expect(tid(page, "action-log").locator("li[data-kind=estop]")).to_have_count(1)

    tid(page, "rearm").click()
    expect(tid(page, "estop-banner")).to_be_hidden(timeout=TIMEOUT_MS)
    # The refusal described the emergency stop: it goes with it.
    expect(status).to_have_text("", timeout=TIMEOUT_MS)
    expect(state).to_have_attribute("data-state", "active", timeout=TIMEOUT_MS)
    expect(tid(page, "action-log").locator("li[data-kind=rearm]")).to_have_count(1)
    # Esc is the keyboard's emergency stop.
    page.keyboard.press("Escape")
    expect(tid(page, "estop-banner")).to_be_visible(timeout=TIMEOUT_MS)
    tid(page, "rearm").click()
    expect(tid(page, "estop-banner")).to_be_hidden(timeout=TIMEOUT_MS)


def test_emergency_stop_is_taken_without_the_control_lease(
    page: Any, base_url: str, served: Served
) -> None:
    """A second operator who does not hold the lease can still stop the arm."""
    import websockets.sync.client as wsc

    open_console(page, base_url)  # "op" holds the lease now
    token = login_token(served.auth, "op2")
    url = base_url.replace("http://", "ws://") + "/ws/control"
    with wsc.connect(url, additional_headers={"Authorization": f"Bearer {token}"}) as ws:
        ws.send('{"type": "keydown", "key": "left"}')
        assert '"ok":false' in ws.recv(timeout=5).replace(" ", "")
        ws.send('{"type": "estop"}')
        assert '"ok":true' in ws.recv(timeout=5).replace(" ", "")
        ws.send('{"type": "rearm"}')  # re-arming is the lease holder's
        assert '"ok":false' in ws.recv(timeout=5).replace(" ", "")
    assert served.console._estop


def test_shortcut_overlay_opens_with_question_mark(
    page: Any, base_url: str, served: Served
) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    help_ = tid(page, "help")
    expect(help_).to_be_hidden()
    page.keyboard.press("?")
    expect(help_).to_be_visible()
    expect(help_).to_contain_text("emergency stop")
    expect(help_).to_contain_text("rotate the wrist while held")
    page.keyboard.press("Escape")  # closes the help; it is not an emergency stop
    expect(help_).to_be_hidden()
    wait_samples(page, 5)
    expect(tid(page, "estop-banner")).to_be_hidden()
    assert not served.console.unit.estopped
    tid(page, "help-open").click()
    expect(help_).to_be_visible()
    tid(page, "help-close").click()
    expect(help_).to_be_hidden()


def test_the_help_names_the_targets_there_are_and_other_keys_say_so(
    page: Any, base_url: str, served: Served
) -> None:
    """Four targets: the help says 1–4, key 7 says it does nothing and why, and that
    message (like every status message) expires instead of staying up."""
    from playwright.sync_api import expect

    page.clock.install()  # time runs; the test may jump it ahead
    open_console(page, base_url)
    page.keyboard.press("?")
    expect(tid(page, "help-targets-keys")).to_have_text("1–4", timeout=TIMEOUT_MS)
    expect(tid(page, "help-targets")).to_contain_text("1 mug, 2 bottle, 3 box, 4 ball")
    page.keyboard.press("?")
    expect(tid(page, "help")).to_be_hidden()
    status = tid(page, "settings-status")
    page.keyboard.press("7")
    expect(status).to_have_text("key 7 does nothing: there are 4 targets (keys 1–4)")
    page.clock.fast_forward(11_000)  # past the 10 s an error message stays up
    expect(status).to_have_text("", timeout=TIMEOUT_MS)


def test_autonomy_log_and_plain_words(page: Any, base_url: str, served: Served) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    log = tid(page, "action-log")
    expect(log.locator("li[data-kind=autonomous]").first).to_contain_text(
        "autonomy turned the wrist to 30° for the box", timeout=TIMEOUT_MS
    )
    expect(tid(page, "autonomy-detail")).to_have_text("turning the wrist to 30° for the box")
    expect(tid(page, "class-bars-caption")).to_contain_text("p*")
    # A manual override shows seconds left, not the server's clock.
    page.keyboard.down("ArrowLeft")
    page.keyboard.up("ArrowLeft")
    expect(tid(page, "autonomy-detail")).to_contain_text("s left", timeout=TIMEOUT_MS)
    assert "t =" not in tid(page, "autonomy-detail").inner_text()
    # The uncertainty axis carries its unit.
    expect(tid(page, "trace-uncertainty")).to_have_attribute("data-unit", "nats")
    expect(tid(page, "value-entropy").locator("xpath=..")).to_contain_text("nats")
    import re

    assert re.search(r"\bclass \d", page.locator("main").inner_text()) is None


def test_view_presets_move_this_viewers_camera(page: Any, base_url: str, served: Served) -> None:
    from playwright.sync_api import expect

    from server.view3d.viser_view import CAMERA_PRESETS

    open_console(page, base_url)
    frame = tid(page, "viser-frame")
    proxied = f"{base_url}/viser/"  # the console serves the 3-D view behind its login
    expect(frame).to_have_attribute("src", proxied)
    names = list(CAMERA_PRESETS)
    expect(tid(page, "view-presets").locator("button")).to_have_count(len(names))
    top = names.index("top")
    tid(page, f"view-preset-{top}").click()
    from urllib.parse import parse_qs, urlparse

    q = parse_qs(urlparse(frame.get_attribute("src") or "").query)
    pos, at = CAMERA_PRESETS["top"]
    assert [float(v) for v in q["initialCameraPosition"][0].split(",")] == list(pos)
    assert [float(v) for v in q["initialCameraLookAt"][0].split(",")] == list(at)
    expect(tid(page, f"view-preset-{top}")).to_have_class("on")
    tid(page, "view-preset-0").click()
    expect(frame).to_have_attribute("src", proxied)


def test_every_page_has_a_favicon(page: Any, served: Served, base_url: str) -> None:
    missing: list[str] = []
    page.on("response", lambda r: missing.append(r.url) if r.status == 404 else None)
    open_console(page, base_url)
    for path in ("/dashboard.html", "/participant.html", "/login.html"):
        page.goto(base_url + path)
        assert (page.locator("link[rel=icon]").get_attribute("href") or "").endswith("favicon.svg")
    page.goto(base_url + "/favicon.svg")
    assert "<svg" in page.content()
    assert missing == [], missing


def test_an_observer_sees_view_only_not_a_fault(page: Any, served: Served) -> None:
    from playwright.sync_api import expect

    browser_login(page, served.url, login_token(served.auth, "obs"))
    page.goto(served.url + "/")
    pill = tid(page, "conn-control")
    expect(pill).to_have_attribute("data-state", "off", timeout=TIMEOUT_MS)
    expect(pill).to_have_text("view only")
    expect(tid(page, "estop")).to_be_hidden()


def test_a_key_the_server_released_is_logged_and_shown(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    """The page holds → while the server lets go of it (here a release of every
    connection's keys, as a lease change does): the page says so instead of showing the
    key as held. The heartbeat fail-safe is set to 5 s, so that on a machine whose cores
    are full a late heartbeat does not release the key first (a full run saw that)."""
    from playwright.sync_api import expect

    from server.wire.protocol import ReleaseAll

    with _served(web_dist, tmp_path, heartbeat_timeout_s=5.0) as s:
        browser_login(page, s.url, s.token)
        open_console(page, s.url)
        page.keyboard.down("ArrowRight")
        expect(tid(page, "autonomy-state")).to_have_attribute(
            "data-state", "suspended", timeout=TIMEOUT_MS
        )
        wait_samples(page, 3)
        released = tid(page, "action-log").locator("li[data-kind=released]")
        expect(released).to_have_count(0)
        s.console.control(ReleaseAll(type="release_all"), source=None)
        expect(released).to_have_count(1, timeout=TIMEOUT_MS)
        expect(tid(page, "held-keys")).to_have_attribute("data-released", "true")
        expect(tid(page, "held-keys")).to_contain_text("press it again")
        page.keyboard.up("ArrowRight")
        expect(tid(page, "held-keys")).to_have_attribute("data-released", "false")


def test_a_lease_refusal_is_shown_in_plain_words(
    page: Any, base_url: str, served: Served, sized: Any
) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)  # "op" takes the free lease
    expect(tid(page, "lease-holder")).to_have_text("op (you)", timeout=TIMEOUT_MS)
    other = sized({"width": 1280, "height": 720})
    browser_login(other, served.url, login_token(served.auth, "op2"))
    open_console(other, served.url)
    other.keyboard.press("Space")
    status = tid(other, "settings-status")
    expect(status).to_contain_text(
        'op has control of the arm: use "Request control"', timeout=TIMEOUT_MS
    )
    assert "/api/" not in status.inner_text()


def test_the_page_says_when_an_absent_holders_lease_was_released(
    page: Any, base_url: str, served: Served
) -> None:
    from playwright.sync_api import expect

    # op2 took the lease without a control connection, then left; its time is up.
    served.auth.lease.absent_release_s = 1e-6
    served.auth.lease.request("op2", "operator")
    open_console(page, base_url)  # "op" opens the console and takes the free lease
    expect(tid(page, "lease-holder")).to_have_text("op (you)", timeout=TIMEOUT_MS)
    note = tid(page, "lease-note")
    expect(note).to_be_visible(timeout=TIMEOUT_MS)
    expect(note).to_contain_text("op2's control lease was released: no control connection")
    assert served.auth.audit.entries(limit=5, action="lease.expire")[0].username == "op2"


#: What each term on the console page is, in a clinician's words with its unit: the
#: element whose tooltip says it, and words the tooltip must contain.
EXPLAINED = {
    "predicted-prob-label": ("chance", "0 to 1"),
    "class-bars-caption": ("each object", "0 to 1", "before calibration"),
    "value-p-calibrated": ("chance", "0 to 1"),
    "value-theta": ("threshold", "0 to 1", "by itself"),
    "value-entropy": ("nats", "less sure"),
    "value-mi": ("nats", "disagree"),
    "value-data-uncertainty": ("σ²", "variance", "image"),
    "latency-infer": ("recognizer", "milliseconds"),
    "latency-total": ("control-loop", "milliseconds"),
    "frame-age": ("camera image", "milliseconds"),
    "overruns": ("longer than",),
}


def test_every_number_says_what_it_is_and_its_unit(
    page: Any, base_url: str, served: Served
) -> None:
    """p̂, p*, θ, σ², nats, infer/tick ms, frame age, overruns and the wrist's 0°: each has a
    tooltip in plain words with its unit, and the help lists them all."""
    from playwright.sync_api import expect

    open_console(page, base_url)
    for testid, words in EXPLAINED.items():
        el = tid(page, testid)
        # The element's own tooltip and its label's (a number sits inside its label).
        title = el.evaluate("e => [e.title, e.parentElement?.title ?? ''].join(' | ')")
        missing = [w for w in words if w not in title]
        assert missing == [], f"{testid}: tooltip {title!r} lacks {missing}"
    zero = page.locator("#h-status small")
    expect(zero).to_have_attribute("title", re.compile(r"degrees.*straight down"))
    tid(page, "help-open").click()
    glossary = tid(page, "glossary")
    expect(glossary).to_be_visible()
    for term in ("p̂", "p*", "θ", "nats", "σ²", "ms", "frame age", "overruns", "0°"):
        expect(glossary.locator(f'tr[data-term="{term}"]')).to_have_count(1)
    expect(glossary).to_contain_text("milliseconds")
    expect(glossary).to_contain_text("0 to 1")


def test_a_degraded_loop_says_what_to_do_and_overruns_show_a_recent_count(
    sized: Any, served: Served, artifacts: Path
) -> None:
    """The red health line names the remedy, not only the symptom, and the longer line
    still leaves the controls on a 1280×720 screen; beside the overruns total, how many
    there were in the last 10 s (the total only grows)."""
    from playwright.sync_api import expect

    page = sized(LAPTOP)
    page.route("**/api/health", _degraded_health)
    browser_login(page, served.url, served.token)
    open_console(page, served.url)
    health = tid(page, "health")
    expect(health).to_have_attribute("data-status", "degraded", timeout=TIMEOUT_MS)
    expect(health).to_contain_text("below 27.0 Hz")
    expect(health).to_contain_text("close other programs")
    expect(health).to_contain_text("--rate")
    assert health.inner_text().count("close other programs") == 1  # one remedy, two symptoms
    # One line however long (the tooltip has it all): the top bar keeps its height.
    box = health.bounding_box()
    line = health.evaluate("e => parseFloat(getComputedStyle(e).lineHeight) || 18")
    assert box["height"] < 1.6 * line, box
    expect(health).to_have_attribute("title", re.compile("close other programs"))
    expect(tid(page, "overruns-recent")).to_have_text(re.compile(r"^\d+ in 10 s$"))
    page.screenshot(path=str(artifacts / "console-1280x720-degraded.png"))
    wanted = (*OPERATOR_VIEW, "viser-box")
    outside = {t: box for t in wanted for ok, box in [in_view(page, t)] if not ok}
    assert outside == {}, f"with the degraded line, off screen at 1280×720: {outside}"
    page.unroute_all(behavior="ignoreErrors")  # a poll in flight ends with the page
