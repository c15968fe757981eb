"""The operator page in a real headless Chromium against a running server.

Every element is found by its data-testid. Waits are Playwright's own (they resolve
when the page changes), never fixed sleeps.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from core.errors import UserError
from server.app import ServerThread, create_app
from server.auth.service import Auth
from server.runtime.console import Console
from server.settings import ConsoleConfig
from server.wire.protocol import AnyControl, ControlAck
from tests.server.auth.helpers import bearer, browser_login, login_token, make_auth
from tests.web.stand_ins import (
    TARGETS,
    DemoArm,
    DemoRecognizer,
    LaggingBus,
    StubViser,
    SyntheticCamera,
)

pytestmark = pytest.mark.e2e

# How long a wait for the page may take: a bound, not a timing claim. Generous, so that a
# loaded 2-core machine (a full run beside other work) never fails a correct page.
TIMEOUT_MS = 15_000


class Served:
    def __init__(self, console: Console, url: str, viser: Any, token: str, auth: Auth) -> None:
        self.console = console
        self.auth = auth
        self.url = url
        self.viser = viser
        self.token = token  # an operator's session
        self.headers = bearer(token)
        self.control_log: list[str] = []


@contextlib.contextmanager
def _served(
    web_dist: Path,
    db_dir: Path,
    port: int = 0,
    view: Callable[[Console], Any] | None = None,
    **config: Any,
) -> Iterator[Served]:
    """The real console app on stand-in devices, served by uvicorn on 127.0.0.1, with
    the accounts of ``tests.server.auth.helpers`` in ``db_dir``; ``view``: the 3-D view
    made for the console (a :class:`StubViser` page when omitted); ``config`` overrides
    console settings."""
    arm = DemoArm(reach_s=1.0)
    auth = make_auth(db_dir)

    def load(model: str) -> DemoRecognizer:
        if model == "bgru":
            return DemoRecognizer(arm, model="bgru")
        raise UserError(f"no trained {model} model")

    console = Console(
        ConsoleConfig.model_validate(
            {"viser": False, "rate_hz": 30.0, "threshold": 0.5, "suspend_s": 3.0, **config}
        ),
        camera=SyntheticCamera(),
        bus=LaggingBus(),
        recognizer=DemoRecognizer(arm, p=0.8),
        load_recognizer=load,
        targets=TARGETS,
        arm=arm,
        trajectory=lambda slot, rng: slot,
    )
    viser = StubViser() if view is None else view(console)
    console.add_view(viser)
    s = Served(console, "", viser, login_token(auth, "op"), auth)
    forward = console.control

    def recording(msg: AnyControl, **kw: Any) -> ControlAck:
        s.control_log.append(msg.type)
        return forward(msg, **kw)

    console.control = recording  # type: ignore[method-assign]
    server = ServerThread(
        create_app(console, auth=auth, web_dist=web_dist), host="127.0.0.1", port=port
    )
    console.start()
    server.start()
    s.url = server.url
    try:
        yield s
    finally:
        server.stop()
        console.stop()
        auth.close()


@pytest.fixture()
def served(web_dist: Path, tmp_path: Path) -> Iterator[Served]:
    with _served(web_dist, tmp_path) as s:
        yield s


@pytest.fixture()
def base_url(served: Served, page: Any) -> str:
    """The console's URL; ``page`` is logged in as an operator."""
    browser_login(page, served.url, served.token)
    return served.url


def tid(page: Any, name: str) -> Any:
    return page.get_by_test_id(name)


def open_console(page: Any, base_url: str) -> None:
    from playwright.sync_api import expect

    page.goto(base_url + "/")
    expect(tid(page, "conn-telemetry")).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)
    expect(tid(page, "conn-control")).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)


def samples(page: Any) -> int:
    return int(tid(page, "trace-probability").get_attribute("data-samples") or 0)


def wait_samples(page: Any, n: int) -> None:
    """Wait until the page has received ``n`` more telemetry messages."""
    start = samples(page)
    page.wait_for_function(
        "([s, n]) => Number(document.querySelector('[data-testid=trace-probability]')"
        ".dataset.samples) >= s + n",
        arg=[start, n],
        timeout=TIMEOUT_MS,
    )


def deg(page: Any, name: str) -> float:
    return float(tid(page, name).get_attribute("data-deg") or "nan")


def test_the_operator_can_hide_the_3d_view_and_the_browser_remembers(
    page: Any, base_url: str, served: Served
) -> None:
    """Hide unloads the 3-D view's frame (nothing left to draw, so it costs no CPU) and
    says why one would; the choice outlives a reload, the console works without the
    view, and Show loads it again through the console's origin."""
    from playwright.sync_api import expect

    open_console(page, base_url)
    frame, toggle, off = tid(page, "viser-frame"), tid(page, "view-toggle"), tid(page, "viser-off")
    expect(frame).to_have_attribute("src", f"{base_url}/viser/")
    expect(toggle).to_have_text("Hide")
    expect(off).to_be_hidden()
    toggle.click()
    expect(frame).to_have_attribute("src", "about:blank")
    expect(frame).to_be_hidden()
    expect(off).to_be_visible()
    expect(off).to_contain_text("half a core")
    expect(toggle).to_have_text("Show")
    expect(toggle).to_have_attribute("aria-pressed", "true")
    expect(tid(page, "view-presets")).to_be_hidden()

    page.reload()
    open_console(page, base_url)  # telemetry and control open without the view
    expect(toggle).to_have_text("Show")
    expect(off).to_be_visible()
    assert frame.get_attribute("src") in (None, "about:blank")
    wait_samples(page, 5)

    toggle.click()
    expect(frame).to_have_attribute("src", f"{base_url}/viser/")
    expect(frame).to_be_visible()
    expect(off).to_be_hidden()
    expect(page.frame_locator("[data-testid=viser-frame]").locator("body")).to_have_text(
        "scene", timeout=TIMEOUT_MS
    )
    page.reload()
    open_console(page, base_url)
    expect(frame).to_have_attribute("src", f"{base_url}/viser/")


def test_page_loads_and_traces_update(
    page: Any, base_url: str, served: Served, artifacts: Path
) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    expect(tid(page, "predicted-target")).to_have_text("box", timeout=TIMEOUT_MS)
    expect(tid(page, "predicted-prob")).to_have_text("80%")
    expect(tid(page, "class-bar-2")).to_have_class("bar predicted")
    expect(tid(page, "value-theta")).to_have_text("0.500")
    expect(tid(page, "target-btn-3")).to_contain_text("ball")
    expect(tid(page, "camera-view")).not_to_have_attribute("data-frames", "0", timeout=TIMEOUT_MS)
    # The 3-D view comes through the console's origin (behind the login), not its port.
    expect(tid(page, "viser-frame")).to_have_attribute("src", f"{base_url}/viser/")
    expect(tid(page, "viser-frame")).to_be_visible()
    expect(page.frame_locator("[data-testid=viser-frame]").locator("body")).to_have_text(
        "scene", timeout=TIMEOUT_MS
    )

    before = samples(page)
    entropy_before = tid(page, "value-mi").inner_text()
    wait_samples(page, 10)
    assert samples(page) >= before + 10
    # uPlot draws the series as canvas paths; the readouts follow the newest sample.
    page.wait_for_function(
        "t => document.querySelector('[data-testid=value-mi]').textContent !== t",
        arg=entropy_before,
        timeout=TIMEOUT_MS,
    )
    assert tid(page, "trace-uncertainty").locator("canvas").count() == 1
    page.screenshot(path=str(artifacts / "console.png"), full_page=True)
    assert (artifacts / "console.png").stat().st_size > 10_000
    page.emulate_media(color_scheme="dark")
    wait_samples(page, 45)  # a few seconds of trace
    page.screenshot(path=str(artifacts / "console-dark.png"), full_page=True)


def test_space_toggles_the_gripper(page: Any, base_url: str, served: Served) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    grip = tid(page, "gripper-state")
    expect(grip).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)
    page.keyboard.press("Space")
    expect(grip).to_have_attribute("data-state", "closed", timeout=TIMEOUT_MS)
    expect(grip).to_have_text("Closed")
    # Auto-repeat: a held space sends one keydown, so it toggles once, not per repeat.
    page.keyboard.down("Space")
    page.keyboard.down("Space")  # Playwright marks the second as a repeat
    page.keyboard.up("Space")
    expect(grip).to_have_attribute("data-state", "open", timeout=TIMEOUT_MS)
    wait_samples(page, 5)
    expect(grip).to_have_attribute("data-state", "open")
    # The on-screen button does the same.
    tid(page, "btn-gripper").click()
    expect(grip).to_have_attribute("data-state", "closed", timeout=TIMEOUT_MS)
    assert served.control_log.count("keydown") == 3


def test_holding_arrow_rotates_and_release_stops(page: Any, base_url: str) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    # Manual mode: autonomy never moves the wrist, so only the keys do.
    tid(page, "mode-manual").click()
    expect(tid(page, "autonomy-state")).to_have_attribute(
        "data-state", "holding", timeout=TIMEOUT_MS
    )
    start = deg(page, "wrist-commanded")

    page.keyboard.down("ArrowRight")
    expect(tid(page, "held-keys")).to_have_attribute("data-held", "right")
    expect(tid(page, "autonomy-state")).to_have_attribute(
        "data-state", "suspended", timeout=TIMEOUT_MS
    )
    page.wait_for_function(
        "d => Number(document.querySelector('[data-testid=wrist-actual]').dataset.deg) > d + 10",
        arg=start,
        timeout=TIMEOUT_MS,
    )
    page.keyboard.up("ArrowRight")
    expect(tid(page, "held-keys")).to_have_attribute("data-held", "")
    wait_samples(page, 3)
    stopped = deg(page, "wrist-commanded")
    assert stopped > start + 10
    wait_samples(page, 10)
    assert deg(page, "wrist-commanded") == pytest.approx(stopped, abs=1e-6)

    # Left rotates the other way; the on-screen button holds while pressed.
    btn = tid(page, "btn-left")
    btn.hover()
    page.mouse.down()
    page.wait_for_function(
        "d => Number(document.querySelector('[data-testid=wrist-commanded]').dataset.deg) < d - 5",
        arg=stopped,
        timeout=TIMEOUT_MS,
    )
    page.mouse.up()
    wait_samples(page, 3)
    after_button = deg(page, "wrist-commanded")
    wait_samples(page, 10)
    assert deg(page, "wrist-commanded") == pytest.approx(after_button, abs=1e-6)


def test_focus_loss_releases_held_keys(page: Any, base_url: str, served: Served) -> None:
    open_console(page, base_url)
    page.keyboard.down("ArrowLeft")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=held-keys]').dataset.held === 'left'"
    )
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=held-keys]').dataset.held === ''"
    )
    wait_samples(page, 3)
    released = deg(page, "wrist-commanded")
    wait_samples(page, 10)
    assert deg(page, "wrist-commanded") == pytest.approx(released, abs=1e-6)
    assert "release_all" in served.control_log
    assert "heartbeat" in served.control_log
    page.keyboard.up("ArrowLeft")

    # The tab becoming hidden does the same.
    page.keyboard.down("ArrowRight")
    page.wait_for_function(
        "() => document.querySelector('[data-testid=held-keys]').dataset.held === 'right'"
    )
    n = served.control_log.count("release_all")
    page.evaluate(
        "() => { Object.defineProperty(document, 'visibilityState', "
        "{value: 'hidden', configurable: true});"
        " document.dispatchEvent(new Event('visibilitychange')); }"
    )
    page.wait_for_function(
        "() => document.querySelector('[data-testid=held-keys]').dataset.held === ''"
    )
    wait_samples(page, 3)
    assert served.control_log.count("release_all") == n + 1
    page.keyboard.up("ArrowRight")


def test_button_rotation_stops_when_the_pointer_leaves(page: Any, base_url: str) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    tid(page, "mode-manual").click()
    btn = tid(page, "btn-right")
    btn.hover()
    page.mouse.down()
    expect(tid(page, "held-keys")).to_have_attribute("data-held", "right")
    tid(page, "predicted-target").hover()  # slide off the button, still pressed
    expect(tid(page, "held-keys")).to_have_attribute("data-held", "")
    page.mouse.up()


def test_theta_control_changes_autonomy(page: Any, base_url: str, served: Served) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    state = tid(page, "autonomy-state")
    # p̂ = 0.8 ≥ θ = 0.5: the wrist turns to the box's grasp angle (30°).
    expect(state).to_have_attribute("data-state", "active", timeout=TIMEOUT_MS)
    page.wait_for_function(
        "() => Math.abs(Number(document.querySelector('[data-testid=wrist-commanded]')"
        ".dataset.deg) - 30) < 0.01",
        timeout=TIMEOUT_MS,
    )
    theta = tid(page, "theta-input")
    theta.fill("0.9")
    theta.press("Enter")
    expect(state).to_have_attribute("data-state", "holding", timeout=TIMEOUT_MS)
    expect(tid(page, "value-theta")).to_have_text("0.900", timeout=TIMEOUT_MS)
    expect(tid(page, "theta-slider")).to_have_value("0.9")
    assert served.console.get_settings().threshold == pytest.approx(0.9)

    theta.fill("0.7")
    theta.press("Enter")
    expect(state).to_have_attribute("data-state", "active", timeout=TIMEOUT_MS)
    assert served.console.get_settings().threshold == pytest.approx(0.7)

    # An out-of-range value is refused with the allowed range, never clamped.
    status = tid(page, "settings-status")
    for typed in ("1.5", "-0.3"):
        theta.fill(typed)
        theta.press("Enter")
        expect(status).to_have_text(
            f"θ must be between 0 and 1, got {typed}; not saved", timeout=TIMEOUT_MS
        )
        expect(status).to_have_class("error")
        assert served.console.get_settings().threshold == pytest.approx(0.7)
    expect(state).to_have_attribute("data-state", "active", timeout=TIMEOUT_MS)
    # The control shows the value in force again once the operator leaves it.
    expect(theta).to_have_value("0.700", timeout=TIMEOUT_MS)


def test_number_keys_pick_targets(page: Any, base_url: str, served: Served) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    expect(tid(page, "target-btn-0")).to_be_visible(timeout=TIMEOUT_MS)
    page.keyboard.press("1")
    expect(tid(page, "predicted-target")).to_have_text("mug", timeout=TIMEOUT_MS)
    expect(tid(page, "target-btn-0")).to_have_class("on")
    expect(tid(page, "activity")).to_contain_text("reaching for mug")
    page.keyboard.press("9")  # no ninth target: ignored
    tid(page, "scripted-run").click()
    expect(tid(page, "activity")).to_contain_text("scripted run 1/6", timeout=TIMEOUT_MS)
    assert "select_target" in served.control_log and "scripted_run" in served.control_log
    assert served.control_log.count("select_target") == 1


def test_page_shows_lost_connection_and_reconnects(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    """Stopping the server marks the page stale; a new server on the same port is
    picked up again without a reload."""
    from playwright.sync_api import expect

    with _served(web_dist, tmp_path) as first:
        browser_login(page, first.url, first.token)
        open_console(page, first.url)
        expect(page.locator("body")).not_to_have_class("stale")
        port = first.url.rsplit(":", 1)[1]
    expect(tid(page, "conn-telemetry")).not_to_have_attribute("data-state", "open")
    expect(page.locator("body")).to_have_class("stale")
    with _served(web_dist, tmp_path, port=int(port)) as second:
        assert second.url == first.url
        expect(tid(page, "conn-telemetry")).to_have_attribute("data-state", "open", timeout=10_000)
        expect(tid(page, "conn-control")).to_have_attribute("data-state", "open", timeout=10_000)
        expect(page.locator("body")).not_to_have_class("stale")
        wait_samples(page, 3)


def test_settings_changed_elsewhere_show_up(page: Any, base_url: str, served: Served) -> None:
    """Another operator (here: a REST client) changes the settings; the page follows."""
    import httpx
    from playwright.sync_api import expect

    open_console(page, base_url)
    expect(tid(page, "model-select")).to_have_value("bmlp")
    r = httpx.put(
        f"{base_url}/api/settings",
        json={"threshold": 0.62, "suspend_s": 5, "model": "bgru"},
        headers=served.headers,
    )
    assert r.status_code == 200, r.text
    expect(tid(page, "theta-input")).to_have_value("0.620", timeout=TIMEOUT_MS)
    expect(tid(page, "suspend-input")).to_have_value("5", timeout=TIMEOUT_MS)
    expect(tid(page, "model-select")).to_have_value("bgru", timeout=TIMEOUT_MS)
    # A rejected change from the page is reported and changes nothing.
    tid(page, "model-select").select_option("bmlp")  # the stand-in has no trained bmlp
    expect(tid(page, "settings-status")).to_contain_text("not saved", timeout=TIMEOUT_MS)
    expect(tid(page, "settings-status")).to_contain_text("no trained bmlp model")
    got = httpx.get(f"{base_url}/api/settings", headers=served.headers)
    assert got.json()["model"] == "bgru"
    expect(tid(page, "model-select")).to_have_value("bgru", timeout=TIMEOUT_MS)


def test_page_marks_stale_when_the_loop_stops(page: Any, served: Served) -> None:
    """The socket can stay open while no ticks come (a stalled loop): still stale."""
    from playwright.sync_api import expect

    browser_login(page, served.url, served.token)
    open_console(page, served.url)
    expect(page.locator("body")).not_to_have_class("stale")
    served.console.loop.stop()
    expect(page.locator("body")).to_have_class("stale", timeout=TIMEOUT_MS)
    expect(tid(page, "conn-telemetry")).to_have_attribute("data-state", "open")


def test_a_session_ended_elsewhere_sends_the_page_to_the_login_page(
    page: Any, base_url: str, served: Served
) -> None:
    """Logging out (here: the same session through the API) closes the page's sockets
    with 4401 and the page goes to the sign-in page, asking to come back."""
    import re

    import httpx
    from playwright.sync_api import expect

    served.auth.session_recheck_s = 0.1
    open_console(page, base_url)
    r = httpx.post(f"{base_url}/api/logout", headers=served.headers)
    assert r.status_code == 204
    expect(page).to_have_url(re.compile(r"/login\.html\?next=%2F"), timeout=TIMEOUT_MS)


def test_health_line_warns_when_the_camera_is_slower_than_configured(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    # The stand-in camera gives a new frame every tick (30 /s); ask for more.
    with _served(web_dist, tmp_path, health_min_camera_hz=100.0) as s:
        browser_login(page, s.url, s.token)
        open_console(page, s.url)
        health = tid(page, "health")
        expect(health).to_have_attribute("data-status", "degraded", timeout=TIMEOUT_MS)
        expect(health).to_contain_text("camera at", timeout=TIMEOUT_MS)
        expect(health).to_contain_text("below 100")


def _hold_right_in_manual_mode(page: Any, base_url: str) -> None:
    from playwright.sync_api import expect

    open_console(page, base_url)
    tid(page, "mode-manual").click()
    expect(tid(page, "autonomy-state")).to_have_attribute(
        "data-state", "holding", timeout=TIMEOUT_MS
    )
    page.keyboard.down("ArrowRight")
    expect(tid(page, "held-keys")).to_have_attribute("data-held", "right")
    expect(tid(page, "autonomy-state")).to_have_attribute(
        "data-state", "suspended", timeout=TIMEOUT_MS
    )


def _stall_main_thread(page: Any, ms: int) -> None:
    page.evaluate(
        "ms => { const t = performance.now(); while (performance.now() - t < ms) {} }", ms
    )


def test_heartbeats_keep_their_pace_while_the_page_is_busy(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    """A 600 ms stall of the page's main thread (heavy drawing) does not stop the
    heartbeats of a held key: they come from a worker. The server receives several
    during the stall (a heartbeat timer on the main thread could not fire in it: at most
    one overdue beat would reach the server as the stall ends).

    Whether the fail-safe then keeps the key is not asserted: on a machine whose cores
    are full the worker's 100 ms beats can still arrive too late for it, and releasing
    the key then is the server's job (a full run of the suite saw that once, at a 450 ms
    fail-safe)."""
    from playwright.sync_api import expect

    with _served(web_dist, tmp_path, heartbeat_timeout_s=0.45) as s:
        browser_login(page, s.url, s.token)
        _hold_right_in_manual_mode(page, s.url)
        beats = s.control_log.count("heartbeat")
        _stall_main_thread(page, 600)
        during = s.control_log.count("heartbeat") - beats
        assert during >= 2, f"{during} heartbeats reached the server during a 600 ms stall"
        before = deg(page, "wrist-commanded")
        page.wait_for_function(  # still held (or pressed again by the page): it turns
            "d => Number(document.querySelector('[data-testid=wrist-commanded]')"
            ".dataset.deg) > d + 3",
            arg=before,
            timeout=TIMEOUT_MS,
        )
        held = tid(page, "held-keys")
        page.keyboard.up("ArrowRight")
        expect(held).to_have_attribute("data-held", "")


def test_a_key_the_server_released_is_shown_and_pressed_again(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    """The page's main thread freezes for 1.6 s while → is held: past the worker's 1 s
    watchdog its heartbeats stop and the server's fail-safe releases the key. The next
    ack says so; the page shows it and, the key still being down, presses it again."""

    # Slow rotation, so the wrist is far from its limit after the freeze.
    with _served(web_dist, tmp_path, manual_rate_deg_s=20.0) as s:
        browser_login(page, s.url, s.token)
        _check_release_and_reassert(page, s.url)


def _check_release_and_reassert(page: Any, base_url: str) -> None:
    from playwright.sync_api import expect

    _hold_right_in_manual_mode(page, base_url)
    _stall_main_thread(page, 1600)
    held = tid(page, "held-keys")
    expect(held).to_have_attribute("data-server-released", "right", timeout=TIMEOUT_MS)
    expect(held).to_have_attribute("data-reasserted", "1")
    expect(tid(page, "settings-status")).to_contain_text("no heartbeat reached it in time")
    # Pressed again: the wrist keeps turning while the key is down.
    before = deg(page, "wrist-commanded")
    page.wait_for_function(
        "d => Number(document.querySelector('[data-testid=wrist-commanded]').dataset.deg) > d + 3",
        arg=before,
        timeout=TIMEOUT_MS,
    )
    page.keyboard.up("ArrowRight")
    expect(held).to_have_attribute("data-held", "")
    # The message was about that moment: an emergency stop (a new state) clears it.
    page.keyboard.press("Escape")
    expect(tid(page, "estop-banner")).to_be_visible(timeout=TIMEOUT_MS)
    expect(tid(page, "settings-status")).to_have_text("", timeout=TIMEOUT_MS)
