"""The session detail page scrubs through the session's recording (camera frame, p̂,
wrist, autonomy, keys and marks on one time axis) and downloads the MCAP file, in a
real headless Chromium against the real app with a recorded study session."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from tests.web.study_app import TIMEOUT_MS, StudyServed, record_session, sign_in, study_served

pytestmark = pytest.mark.e2e


@pytest.fixture()
def served(web_dist: Path, tmp_path: Path) -> Iterator[StudyServed]:
    with study_served(web_dist, tmp_path / "console.db", recordings_dir=tmp_path / "rec") as s:
        yield s


def test_scrub_a_sessions_recording_and_download_it(
    page: Any, served: StudyServed, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    sid = record_session(served)
    files = served.api().get(f"/api/sessions/{sid}").json()["recordings"]
    assert len(files) == 1
    sign_in(page, served.url, "clara", f"/dashboard.html?session={sid}")
    review = page.get_by_test_id("rec-review")
    expect(review).to_have_attribute("data-ready", "true", timeout=TIMEOUT_MS)
    frames = int(review.get_attribute("data-frames"))
    assert frames > 20
    assert review.get_attribute("data-keys") == "2"  # keydown + keyup
    assert review.get_attribute("data-marks") == "1"
    assert review.get_attribute("data-complete") == "true"  # closed when the session stopped

    def frame_loaded() -> bool:
        return bool(
            page.get_by_test_id("rec-frame").evaluate("i => i.complete && i.naturalWidth > 0")
        )

    expect(review).to_have_attribute("data-t", "0.000")
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=rec-frame]');"
        " return i.complete && i.naturalWidth > 0; }",
        timeout=TIMEOUT_MS,
    )
    first_src = page.get_by_test_id("rec-frame").get_attribute("src")

    # Scrub with the keyboard to the end: frame, p̂, wrist and autonomy follow.
    scrub = page.get_by_test_id("rec-scrub")
    scrub.focus()
    page.keyboard.press("End")
    end = float(scrub.get_attribute("max"))
    assert end > 1.0
    expect(review).not_to_have_attribute("data-t", "0.000", timeout=TIMEOUT_MS)
    assert abs(float(review.get_attribute("data-t")) - end) < 0.002  # the slider's step
    last_src = page.get_by_test_id("rec-frame").get_attribute("src")
    assert last_src != first_src
    page.wait_for_function(
        "() => { const i = document.querySelector('[data-testid=rec-frame]');"
        " return i.complete && i.naturalWidth > 0; }",
        timeout=TIMEOUT_MS,
    )
    assert frame_loaded()
    expect(page.get_by_test_id("rec-p")).to_have_text("p̂ 0.80")  # the stand-in's p̂
    expect(page.get_by_test_id("rec-key")).to_have_text("last key: ← released")
    expect(page.get_by_test_id("rec-autonomy")).not_to_have_text("autonomy –")
    assert review.get_attribute("data-autonomy") in ("active", "holding", "suspended", "blocked")

    # Back to the start: before the key press.
    page.keyboard.press("Home")
    expect(review).to_have_attribute("data-t", "0.000", timeout=TIMEOUT_MS)
    expect(page.get_by_test_id("rec-key")).to_have_text("last key: –")

    # Each → is one camera frame, not a millisecond.
    tl = served.api().get(f"/api/sessions/{sid}/recordings/0/timeline").json()
    for k in range(1, 6):
        page.keyboard.press("ArrowRight")
        expect(review).to_have_attribute("data-frame-t", str(tl["frames"][k]), timeout=TIMEOUT_MS)
    page.keyboard.press("ArrowLeft")
    expect(review).to_have_attribute("data-frame-t", str(tl["frames"][4]), timeout=TIMEOUT_MS)
    # The server's reason names the object, as the console page does.
    page.keyboard.press("End")
    expect(page.get_by_test_id("rec-autonomy")).not_to_contain_text("class ")

    # A click on the chart moves the time there.
    box = page.get_by_test_id("rec-chart").locator(".u-over").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.75, box["y"] + box["height"] / 2)
    t = float(review.get_attribute("data-t"))
    assert 0.5 * end < t < end

    # Download: the file the server recorded, which the mcap reader opens.
    with page.expect_download(timeout=TIMEOUT_MS) as got:
        page.get_by_test_id("rec-download").click()
    saved = tmp_path / "download.mcap"
    got.value.save_as(saved)
    assert got.value.suggested_filename == files[0]
    with open(saved, "rb") as f:
        n_camera = sum(1 for _ in make_reader(f).iter_messages(topics=["/camera"]))
    assert n_camera == frames


def test_the_console_page_toggles_recording(page: Any, served: StudyServed, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    sign_in(page, served.url, "olga", "/")
    toggle = page.get_by_test_id("record-toggle")
    status = page.get_by_test_id("record-status")
    expect(status).to_have_text("not recording", timeout=TIMEOUT_MS)
    toggle.click()
    expect(toggle).to_have_attribute("data-on", "true", timeout=TIMEOUT_MS)
    expect(status).to_contain_text("free run → run-")
    name = status.inner_text().split("→ ")[1]
    toggle.click()
    expect(status).to_have_text("not recording", timeout=TIMEOUT_MS)
    with open(tmp_path / "rec" / name, "rb") as f:
        assert make_reader(f).get_summary() is not None  # a complete file


def test_the_console_page_says_when_a_recording_cannot_be_made(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    """A recordings path that cannot hold files: the toggle is refused, and the status
    says NOT RECORDING with the reason rather than looking idle."""
    from playwright.sync_api import expect

    (tmp_path / "rec").write_text("not a folder")
    with study_served(web_dist, tmp_path / "console.db", recordings_dir=tmp_path / "rec") as s:
        sign_in(page, s.url, "olga", "/")
        status = page.get_by_test_id("record-status")
        expect(status).to_have_text("not recording", timeout=TIMEOUT_MS)
        page.get_by_test_id("record-toggle").click()
        expect(status).to_contain_text("not changed: ", timeout=TIMEOUT_MS)
        page.reload()
        expect(status).to_contain_text("NOT RECORDING: ", timeout=TIMEOUT_MS)


def test_a_replay_in_the_console_is_marked_as_one(
    page: Any, web_dist: Path, tmp_path: Path
) -> None:
    from playwright.sync_api import expect

    from server.app import ServerThread, create_app
    from server.recording.playback import PlaybackBackend
    from tests.server.auth.helpers import browser_login, login_token, make_auth
    from tests.server.recording.test_playback import recorded

    backend = PlaybackBackend(recorded(tmp_path, n=300), speed=1.0)
    auth = make_auth(tmp_path / "db")
    server = ServerThread(create_app(backend, auth=auth, web_dist=web_dist), port=0)
    try:
        server.start()
        backend.start()
        browser_login(page, server.url, login_token(auth, "obs"))
        page.goto(server.url + "/")
        expect(page.get_by_test_id("replay-banner")).to_be_visible(timeout=TIMEOUT_MS)
        expect(page.get_by_test_id("replay-banner-text")).to_have_text("run.mcap at 1×")
        expect(page.get_by_test_id("wrist-actual")).to_have_attribute(
            "data-deg", "40.00", timeout=TIMEOUT_MS
        )
    finally:
        server.stop()
        backend.stop()
        auth.close()


def test_undone_marks_are_not_drawn_as_marks(
    page: Any, served: StudyServed, artifacts: Path
) -> None:
    """Enter ×3, U, Enter ×4, S, then Detail: the recording chart draws the session's six
    marks, as the detail chart does, and the undone one apart."""
    from playwright.sync_api import expect

    pid = served.api().post("/api/participants", json={"code": "P01"}).json()["id"]
    sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
    expect(page.get_by_test_id("schedule")).to_be_visible(timeout=TIMEOUT_MS)
    page.get_by_test_id("start-next").click()
    panel = page.get_by_test_id("run-panel")
    expect(panel).to_have_attribute("data-status", "running", timeout=TIMEOUT_MS)
    sid = int(panel.get_attribute("data-session-id") or 0)
    action = page.get_by_test_id("run-instruction")
    for n in (1, 2, 3):
        page.keyboard.press("Enter")
        expect(action).to_have_attribute("data-action", str(n), timeout=TIMEOUT_MS)
    page.keyboard.press("u")
    expect(action).to_have_attribute("data-action", "2", timeout=TIMEOUT_MS)
    for n in (3, 4, 5, 6):
        page.keyboard.press("Enter")
        expect(action).to_have_attribute("data-action", str(n), timeout=TIMEOUT_MS)
    page.keyboard.press("s")
    expect(panel).to_have_attribute("data-status", "completed", timeout=TIMEOUT_MS)

    page.get_by_test_id(f"detail-{sid}").click()
    expect(page.get_by_test_id("detail-trace")).to_have_attribute(
        "data-marks", "6", timeout=TIMEOUT_MS
    )
    review = page.get_by_test_id("rec-review")
    expect(review).to_have_attribute("data-ready", "true", timeout=TIMEOUT_MS)
    expect(review).to_have_attribute("data-marks", "6")
    expect(review).to_have_attribute("data-undone-marks", "1")
    expect(review).to_have_attribute("data-counting-errors", "0")
    expect(page.get_by_test_id("rec-legend")).to_contain_text("undone")
    review.screenshot(path=str(artifacts / "recording-review-undo.png"))
