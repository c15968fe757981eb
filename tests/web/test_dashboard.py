"""The clinician dashboard and the participant screen in a real headless Chromium
against the real console app with access control and study storage."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.db.engine import open_database, sqlite_url
from server.study.schemas import ParticipantCreate
from server.study.service import StudyService
from tests.web.study_app import (
    TIMEOUT_MS,
    StudyServed,
    run_session,
    sign_in,
    study_served,
)

pytestmark = pytest.mark.e2e


@pytest.fixture()
def served(web_dist: Path, tmp_path: Path) -> Iterator[StudyServed]:
    with study_served(web_dist, tmp_path / "console.db") as s:
        yield s


def tid(page: Any, name: str) -> Any:
    return page.get_by_test_id(name)


def instruction(served: StudyServed, sid: int) -> str:
    got = served.api().get(f"/api/sessions/{sid}").json()["instruction"]
    return "" if got is None else str(got["text"])


def test_lists_a_participant_made_through_the_api(page: Any, served: StudyServed) -> None:
    from playwright.sync_api import expect

    api = served.api()
    r = api.post("/api/participants", json={"code": "P07", "notes": "left-handed"})
    assert r.status_code == 201, r.text
    pid = r.json()["id"]
    sign_in(page, served.url, "clara", "/dashboard.html")
    row = tid(page, f"participant-row-{pid}")
    expect(row).to_be_visible(timeout=TIMEOUT_MS)
    expect(row.get_by_test_id("participant-code")).to_have_text("P07")
    expect(row.get_by_test_id("participant-progress")).to_have_text("0 / 24")
    # One participant: its schedule opens by itself, 24 sessions, 12 per mode.
    expect(tid(page, "schedule")).to_be_visible()
    rows = tid(page, "schedule-body").locator("tr")
    expect(rows).to_have_count(24)
    modes = [
        m.strip()
        for m in tid(page, "schedule-body")
        .locator("td.mode-shared, td.mode-manual")
        .all_inner_texts()
    ]
    assert modes.count("shared") == 12 and modes.count("manual") == 12
    first = r.json()["first_mode"]
    assert modes[0] == first


def test_add_participant_from_the_dashboard(page: Any, served: StudyServed) -> None:
    from playwright.sync_api import expect

    sign_in(page, served.url, "clara", "/dashboard.html")
    expect(tid(page, "participants-empty")).to_be_visible(timeout=TIMEOUT_MS)
    tid(page, "add-participant-code").fill("bad code!")
    tid(page, "add-participant-submit").click()
    expect(tid(page, "dash-status")).to_have_class("status-line error", timeout=TIMEOUT_MS)
    assert served.api().get("/api/participants").json() == []
    tid(page, "add-participant-code").fill("P01")
    tid(page, "add-participant-submit").click()
    expect(tid(page, "schedule-title")).to_contain_text("P01", timeout=TIMEOUT_MS)
    codes = [p["code"] for p in served.api().get("/api/participants").json()]
    assert codes == ["P01"]


def test_a_session_from_start_to_stop(page: Any, served: StudyServed, artifacts: Path) -> None:
    from playwright.sync_api import expect

    pid = served.api().post("/api/participants", json={"code": "P01"}).json()["id"]
    sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
    expect(tid(page, "schedule")).to_be_visible(timeout=TIMEOUT_MS)
    screen = page.context.new_page()
    screen.goto(served.url + "/participant.html")
    expect(tid(screen, "participant-screen")).to_have_attribute(
        "data-status", "waiting", timeout=TIMEOUT_MS
    )

    tid(page, "start-next").click()
    panel = tid(page, "run-panel")
    expect(panel).to_have_attribute("data-status", "running", timeout=TIMEOUT_MS)
    cur = served.api().get("/api/sessions/current").json()
    sid = cur["id"]
    assert cur["participant_id"] == pid and cur["ordinal"] == 0
    expect(tid(page, "run-start-number")).to_have_text(str(cur["start_number"]))
    assert 80 <= cur["start_number"] <= 100
    expect(tid(page, "run-instruction")).to_have_text(instruction(served, sid))
    expect(tid(page, "run-action")).to_have_text("1 of 6")
    # The participant screen follows: big start number and the same instruction.
    expect(tid(screen, "participant-number")).to_have_text(
        str(cur["start_number"]), timeout=TIMEOUT_MS
    )
    expect(tid(screen, "participant-instruction")).to_have_text(instruction(served, sid))

    # Enter marks the first action; the instruction moves on, on both screens.
    first = instruction(served, sid)
    page.keyboard.press("Enter")
    expect(tid(page, "run-instruction")).to_have_attribute("data-action", "1", timeout=TIMEOUT_MS)
    second = instruction(served, sid)
    assert second != first
    expect(tid(page, "run-instruction")).to_have_text(second)
    expect(tid(page, "run-action")).to_have_text("2 of 6")
    expect(tid(page, "run-split-0")).to_be_visible()
    expect(tid(screen, "participant-instruction")).to_have_text(second, timeout=TIMEOUT_MS)

    # The button marks too; C records a counting error.
    tid(page, "btn-mark").click()
    expect(tid(page, "run-instruction")).to_have_attribute("data-action", "2", timeout=TIMEOUT_MS)
    page.keyboard.press("c")
    expect(tid(page, "run-counting-errors")).to_have_text("1", timeout=TIMEOUT_MS)
    for n in range(3, 7):
        page.keyboard.press("Enter")
        expect(tid(page, "run-instruction")).to_have_attribute(
            "data-action", str(n), timeout=TIMEOUT_MS
        )
    expect(tid(page, "run-instruction")).to_have_text("All six actions done: stop the session.")
    expect(tid(page, "btn-mark")).to_be_disabled()
    expect(tid(screen, "participant-instruction")).to_have_text(
        "Done: wait for the clinician.", timeout=TIMEOUT_MS
    )
    page.screenshot(path=str(artifacts / "dashboard-session.png"), full_page=True)
    screen.screenshot(path=str(artifacts / "participant-screen.png"))

    # S stops: the session is completed on disk with six marks and one counting error.
    page.keyboard.press("s")
    expect(panel).to_have_attribute("data-status", "completed", timeout=TIMEOUT_MS)
    got = served.api().get(f"/api/sessions/{sid}").json()
    assert got["status"] == "completed" and got["marks"] == 6 and got["counting_errors"] == 1
    expect(tid(page, "session-row-0").get_by_test_id("session-status")).to_have_text("completed")
    expect(tid(page, f"participant-row-{pid}").get_by_test_id("participant-progress")).to_have_text(
        "1 / 24"
    )
    expect(tid(screen, "participant-screen")).to_have_attribute(
        "data-status", "waiting", timeout=TIMEOUT_MS
    )
    screen.close()


def test_results_table_plot_and_csv(page: Any, served: StudyServed, artifacts: Path) -> None:
    from playwright.sync_api import expect

    study, clock = served.study, served.clock
    a = study.create_participant(ParticipantCreate(code="P01", seed=1)).id
    b = study.create_participant(ParticipantCreate(code="P02", seed=2)).id
    # ABBA: six sessions of the first mode, then four of the second (n = 4 leaves two
    # after dropping the fastest and the slowest, enough for an SD).
    for pid, base in ((a, 20.0), (b, 24.0)):
        for k in range(10):
            run_session(study, clock, pid, base + k % 4)
    api = served.api()
    res = api.get("/api/results").json()
    sign_in(page, served.url, "clara", "/dashboard.html")
    for p in res["participants"]:
        row = tid(page, f"results-row-{p['participant_code']}")
        expect(row).to_be_visible(timeout=TIMEOUT_MS)
        for mode in ("shared", "manual"):
            m = p[mode]
            assert m["mean_s"] is not None
            expect(row.get_by_test_id(f"results-{mode}")).to_have_text(
                f"{m['mean_s']:.2f} ({m['sd_s']:.2f})"
            )
        expect(row.get_by_test_id("results-improvement")).to_have_text(
            f"{p['improvement_pct']:.1f} %"
        )
    expect(tid(page, "results-overall-improvement")).to_have_text(
        f"{res['overall_improvement_pct']:.1f} %"
    )
    bars = tid(page, "results-plot").locator("rect")
    expect(bars).to_have_count(4)
    for i, p in enumerate(res["participants"]):
        for mode in ("shared", "manual"):
            expect(tid(page, f"bar-{i}-{mode}")).to_have_attribute(
                "data-value", f"{p[mode]['mean_s']:.3f}"
            )
    href = tid(page, "results-csv").get_attribute("href")
    csv = api.get(href)
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0].startswith("participant,mode")
    page.screenshot(path=str(artifacts / "dashboard-results.png"), full_page=True)


def test_session_detail_shows_its_traces(page: Any, served: StudyServed, artifacts: Path) -> None:
    from playwright.sync_api import expect

    study, clock = served.study, served.clock
    pid = study.create_participant(ParticipantCreate(code="P03", seed=3)).id
    sid = study.start_next(pid).id
    for i in range(12):
        clock.advance(0.5)
        p = 0.3 + 0.05 * i
        assert study.record(
            "estimate", {"target": 1, "p": p, "entropy": 1.0 - p, "mi": 0.1, "du": 0.2}
        )
        if i % 2 == 1:
            study.mark(sid)
    study.stop(sid)
    study.flush()
    sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
    tid(page, f"detail-{sid}").click()
    detail = tid(page, "detail")
    expect(detail).to_have_attribute("data-session-id", str(sid), timeout=TIMEOUT_MS)
    # The console's own recorder may add estimates of the live loop to ours.
    events = served.api().get(f"/api/sessions/{sid}").json()["events"]
    estimates = [e for e in events if e["kind"] == "estimate"]
    assert len(estimates) >= 12
    expect(tid(page, "detail-trace")).to_have_attribute("data-samples", str(len(estimates)))
    expect(tid(page, "detail-trace")).to_have_attribute("data-marks", "6")
    expect(tid(page, "detail-trace").locator("canvas")).to_have_count(1)
    expect(tid(page, "detail-marks").locator("li")).to_have_count(6)
    expect(tid(page, "detail-fact-status")).to_have_text("completed")
    tid(page, "detail").screenshot(path=str(artifacts / "dashboard-detail.png"))


def _interrupt(db_path: Path, code: str, seed: int) -> None:
    """Start a session and leave it running, as a crashed server would."""
    db = open_database(sqlite_url(db_path))
    svc = StudyService(db)
    try:
        pid = svc.create_participant(ParticipantCreate(code=code, seed=seed)).id
        sid = svc.start_next(pid).id
        svc.mark(sid)
    finally:
        svc.close()
        db.close()


def test_interrupted_sessions_resume_and_redo(page: Any, web_dist: Path, tmp_path: Path) -> None:
    from playwright.sync_api import expect

    db_path = tmp_path / "console.db"
    _interrupt(db_path, "P01", 1)
    # A restart marks P01's session interrupted; then P02's is left running too.
    db = open_database(sqlite_url(db_path))
    svc = StudyService(db)
    assert len(svc.recovered) == 1
    svc.close()
    db.close()
    _interrupt(db_path, "P02", 2)
    with study_served(web_dist, db_path) as served:
        people = {p["code"]: p["id"] for p in served.api().get("/api/participants").json()}
        sign_in(page, served.url, "clara", "/dashboard.html")
        for pid in people.values():
            expect(
                tid(page, f"participant-row-{pid}").get_by_test_id("participant-state")
            ).to_have_text("interrupted", timeout=TIMEOUT_MS)
        tid(page, f"participant-row-{people['P01']}").click()
        expect(tid(page, "schedule-title")).to_contain_text("P01", timeout=TIMEOUT_MS)
        row = tid(page, "session-row-0")
        expect(row).to_have_attribute("data-status", "interrupted", timeout=TIMEOUT_MS)
        first = row.get_attribute("data-session-id")
        tid(page, f"redo-{first}").click()
        expect(tid(page, "session-row-0")).to_have_attribute(
            "data-status", "redone", timeout=TIMEOUT_MS
        )
        expect(tid(page, "session-row-0-1")).to_have_attribute("data-status", "scheduled")

        tid(page, f"participant-row-{people['P02']}").click()
        expect(tid(page, "schedule-title")).to_contain_text("P02", timeout=TIMEOUT_MS)
        row = tid(page, "session-row-0")
        expect(row).to_have_attribute("data-status", "interrupted", timeout=TIMEOUT_MS)
        second = row.get_attribute("data-session-id")
        tid(page, f"resume-{second}").click()
        panel = tid(page, "run-panel")
        expect(panel).to_have_attribute("data-status", "running", timeout=TIMEOUT_MS)
        # The mark made before the crash is kept: the instruction continues at action 2.
        expect(tid(page, "run-action")).to_have_text("2 of 6")
        expect(tid(page, "run-instruction")).to_have_text(instruction(served, int(second or 0)))


def test_observer_sees_the_dashboard_read_only(page: Any, served: StudyServed) -> None:
    from playwright.sync_api import expect

    served.api().post("/api/participants", json={"code": "P01"})
    sign_in(page, served.url, "otto", "/dashboard.html")
    expect(tid(page, "schedule")).to_be_visible(timeout=TIMEOUT_MS)
    for b in ("start-next", "add-participant-submit"):
        expect(tid(page, b)).to_be_disabled()
    page.keyboard.press("s")
    assert served.api().get("/api/sessions/current").json() is None


def test_session_time_is_the_sixth_mark_and_undo_keeps_the_record(
    page: Any, served: StudyServed
) -> None:
    """Issue items 3 and 4: a mistaken mark and a counting error are undone (as undo
    events), the session's time is the sixth mark however late Stop comes, and Table III
    uses that time."""
    from playwright.sync_api import expect

    pid = served.api().post("/api/participants", json={"code": "P01"}).json()["id"]
    sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
    expect(tid(page, "schedule")).to_be_visible(timeout=TIMEOUT_MS)
    tid(page, "start-next").click()
    panel = tid(page, "run-panel")
    expect(panel).to_have_attribute("data-status", "running", timeout=TIMEOUT_MS)
    sid = int(panel.get_attribute("data-session-id") or 0)
    expect(tid(page, "btn-undo")).to_be_disabled()

    served.clock.advance(3.0)
    page.keyboard.press("Enter")
    expect(tid(page, "run-instruction")).to_have_attribute("data-action", "1", timeout=TIMEOUT_MS)
    page.keyboard.press("Enter")  # a mistaken second mark
    expect(tid(page, "run-instruction")).to_have_attribute("data-action", "2", timeout=TIMEOUT_MS)
    page.keyboard.press("c")
    expect(tid(page, "run-counting-errors")).to_have_text("1", timeout=TIMEOUT_MS)
    # A note on the counting error, typed while the session runs.
    note = tid(page, "run-error-note-0")
    note.fill("said 85 after 87")
    note.press("Enter")
    expect(note).to_have_attribute("data-saved", "true", timeout=TIMEOUT_MS)
    page.keyboard.press("u")  # the counting error first (the newest)
    expect(tid(page, "run-counting-errors")).to_have_text("0", timeout=TIMEOUT_MS)
    tid(page, "btn-undo").click()  # then the mistaken mark
    expect(tid(page, "run-instruction")).to_have_attribute("data-action", "1", timeout=TIMEOUT_MS)
    expect(tid(page, "run-action")).to_have_text("2 of 6")
    expect(tid(page, "run-splits").locator("li")).to_have_count(1)

    for n in range(2, 7):
        served.clock.advance(3.0)
        page.keyboard.press("Enter")
        expect(tid(page, "run-instruction")).to_have_attribute(
            "data-action", str(n), timeout=TIMEOUT_MS
        )
    sixth = served.api().get(f"/api/sessions/{sid}").json()["splits"][5]["t"]
    served.clock.advance(4.0)  # the clinician is slow to press Stop
    page.keyboard.press("s")
    expect(panel).to_have_attribute("data-status", "completed", timeout=TIMEOUT_MS)
    got = served.api().get(f"/api/sessions/{sid}").json()
    assert got["duration_s"] == pytest.approx(sixth)
    assert got["stop_s"] >= sixth + 4.0
    kinds = [e["kind"] for e in got["events"]]
    assert kinds.count("mark") == 7 and kinds.count("undo") == 2
    assert kinds.count("counting_error") == 1 and kinds.count("note") == 1
    expect(tid(page, "run-timer")).to_have_text(clock_text(sixth))
    row = tid(page, "session-row-0")
    expect(row.get_by_test_id("session-time")).to_have_text(f"{sixth:.1f} s")
    rows = served.api().get("/api/results").json()["participants"][0]
    mode = got["mode"]
    assert rows[mode]["times_s"] == [pytest.approx(sixth)]


def clock_text(s: float) -> str:
    m = int(s // 60)
    return f"{m}:{s - 60 * m:04.1f}"


def test_early_stop_is_incomplete_and_a_completed_session_can_be_redone(
    page: Any, served: StudyServed
) -> None:
    """Issue item 4: a session stopped with fewer than six marks asks first, then is
    incomplete and out of the results; a completed one is redone from the schedule."""
    from playwright.sync_api import expect

    study, clock = served.study, served.clock
    pid = study.create_participant(ParticipantCreate(code="P01", seed=1)).id
    done = run_session(study, clock, pid, 20.0)
    sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
    expect(tid(page, "session-row-0")).to_have_attribute(
        "data-status", "completed", timeout=TIMEOUT_MS
    )
    tid(page, "start-next").click()
    panel = tid(page, "run-panel")
    expect(panel).to_have_attribute("data-status", "running", timeout=TIMEOUT_MS)
    sid = int(panel.get_attribute("data-session-id") or 0)
    page.keyboard.press("Enter")
    expect(tid(page, "run-instruction")).to_have_attribute("data-action", "1", timeout=TIMEOUT_MS)
    page.keyboard.press("s")  # one of six marks: the page asks first
    expect(tid(page, "btn-startstop")).to_have_attribute("data-confirm", "true")
    expect(tid(page, "dash-status")).to_contain_text("incomplete")
    assert served.api().get(f"/api/sessions/{sid}").json()["status"] == "running"
    page.keyboard.press("s")
    expect(panel).to_have_attribute("data-status", "incomplete", timeout=TIMEOUT_MS)
    expect(tid(page, "session-row-1")).to_have_attribute("data-status", "incomplete")
    expect(tid(page, f"participant-row-{pid}").get_by_test_id("participant-state")).to_have_text(
        "incomplete"
    )
    res = served.api().get("/api/results").json()["participants"][0]
    assert res["shared"]["n"] + res["manual"]["n"] == 1

    # Redo the incomplete one (at once) and the completed one (after a confirmation).
    tid(page, f"redo-{sid}").click()
    expect(tid(page, "session-row-1-1")).to_have_attribute(
        "data-status", "scheduled", timeout=TIMEOUT_MS
    )
    tid(page, f"redo-{done}").click()
    expect(tid(page, f"redo-{done}")).to_have_text("Confirm redo")
    assert served.api().get(f"/api/sessions/{done}").json()["status"] == "completed"
    tid(page, f"redo-{done}").click()
    expect(tid(page, "session-row-0")).to_have_attribute(
        "data-status", "redone", timeout=TIMEOUT_MS
    )
    expect(tid(page, "session-row-0-1")).to_have_attribute("data-status", "scheduled")
    res = served.api().get("/api/results").json()["participants"][0]
    assert res["shared"]["n"] + res["manual"]["n"] == 0


def test_participants_are_edited_and_the_schedule_names_the_objects(
    page: Any, served: StudyServed
) -> None:
    from playwright.sync_api import expect

    api = served.api()
    pid = api.post("/api/participants", json={"code": "P01", "notes": "x"}).json()["id"]
    sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
    expect(tid(page, "edit-participant-code")).to_have_value("P01", timeout=TIMEOUT_MS)
    tid(page, "edit-participant-code").fill("P01a")
    tid(page, "edit-participant-notes").fill("left-handed; glasses")
    tid(page, "edit-participant-save").click()
    expect(tid(page, f"participant-row-{pid}").get_by_test_id("participant-code")).to_have_text(
        "P01a", timeout=TIMEOUT_MS
    )
    got = api.get(f"/api/participants/{pid}").json()
    assert got["code"] == "P01a" and got["notes"] == "left-handed; glasses"
    first = got["schedule"][0]
    expect(tid(page, "session-row-0").get_by_test_id("session-layout")).to_have_text(
        " · ".join(first["near_row"])
    )
    assert sorted(first["near_row"]) == ["bottle", "box", "mug"]
    expect(tid(page, "schedule-legend")).to_contain_text("N1, N2, N3")


def test_schedule_rows_stay_one_line_at_1280x720(
    browser: Any, served: StudyServed, artifacts: Path
) -> None:
    """Each schedule row is one line tall at a laptop's size: the near row's object names
    stay on one line instead of wrapping to three, and no cell spills out of the panel."""
    from playwright.sync_api import expect

    api = served.api()
    pid = api.post("/api/participants", json={"code": "P01"}).json()["id"]
    # Done sessions carry a time and their Redo and Detail buttons: the widest rows.
    for marks in (6, 6, 2):
        sid = api.post("/api/sessions", json={"participant_id": pid}).json()["id"]
        for _ in range(marks):
            api.post(f"/api/sessions/{sid}/mark")
        api.post(f"/api/sessions/{sid}/stop")
    ctx = browser.new_context(viewport={"width": 1280, "height": 720}, device_scale_factor=1)
    try:
        page = ctx.new_page()
        sign_in(page, served.url, "clara", f"/dashboard.html?participant={pid}")
        rows = tid(page, "schedule-body").locator("tr")
        expect(rows).to_have_count(24, timeout=TIMEOUT_MS)
        page.screenshot(path=str(artifacts / "dashboard-schedule-1280x720.png"), full_page=True)
        heights = rows.evaluate_all("rows => rows.map(r => r.getBoundingClientRect().height)")
        assert max(heights) <= 36, f"schedule rows up to {max(heights):.0f} px tall"
        layout = tid(page, "session-row-0").get_by_test_id("session-layout")
        line = layout.evaluate("e => parseFloat(getComputedStyle(e).lineHeight) || 20")
        assert layout.bounding_box()["height"] < 2 * line + 8, "the object names wrap"
        panel = tid(page, "schedule").bounding_box()
        table = tid(page, "schedule-table").bounding_box()
        assert table["x"] + table["width"] <= panel["x"] + panel["width"] + 0.5, (table, panel)
    finally:
        ctx.close()
