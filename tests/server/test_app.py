import pytest

from server.wire.protocol import Health, Settings


def test_health_reports_loop_and_devices(serve) -> None:  # type: ignore[no-untyped-def]
    # Rate warnings off: this is about the devices (rates: tests/server/test_health.py),
    # and a loaded test machine may not keep 60 Hz.
    s = serve(health_min_rate_fraction=0.0, health_max_overrun_fraction=1.0)
    r = s.http.get(f"{s.url}/api/health")
    assert r.status_code == 200
    h = Health.model_validate(r.json())
    assert h.status == "ok" and h.devices_healthy
    assert h.ticks >= 1 and h.target_rate_hz == 60.0
    assert h.model == "bmlp" and h.devices == "sim"


def test_settings_get_and_put(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    got = Settings.model_validate(s.http.get(f"{s.url}/api/settings").json())
    assert got == Settings(threshold=0.5, mode="shared", suspend_s=3.0, model="bmlp")
    r = s.http.put(f"{s.url}/api/settings", json={"threshold": 0.7, "mode": "manual"})
    assert r.status_code == 200, r.text
    assert r.json()["threshold"] == 0.7 and r.json()["mode"] == "manual"
    cfg = s.console.unit.config
    assert cfg.threshold == 0.7 and cfg.mode == "manual" and cfg.suspend_s == 3.0


@pytest.mark.parametrize(
    "body",
    [
        {"threshold": 1.5},
        {"threshold": -0.01},
        {"suspend_s": -1},
        {"mode": "auto"},
        {"model": "mlp"},
        {"threshold": 0.2, "mode": "bogus"},  # one bad field: the good one is not applied
        {"unknown": 1},
    ],
)
def test_invalid_settings_are_rejected_and_nothing_changes(serve, body) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    before = s.http.get(f"{s.url}/api/settings").json()
    r = s.http.put(f"{s.url}/api/settings", json=body)
    assert r.status_code == 422
    assert s.http.get(f"{s.url}/api/settings").json() == before
    assert s.console.unit.config.threshold == before["threshold"]


def test_model_switch_reloads_the_recognizer(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    old = s.console.loop.recognizer
    r = s.http.put(f"{s.url}/api/settings", json={"model": "bgru"})
    assert r.status_code == 200 and r.json()["model"] == "bgru"
    assert s.console.loop.recognizer is not old
    assert s.console.loop.recognizer.model_name == "bgru"
    assert s.http.get(f"{s.url}/api/health").json()["model"] == "bgru"


def test_failed_model_switch_changes_nothing(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    s.http.put(f"{s.url}/api/settings", json={"model": "bgru"})
    rec = s.console.loop.recognizer
    r = s.http.put(f"{s.url}/api/settings", json={"model": "bmlp", "threshold": 0.9})
    assert r.status_code == 409 and "no trained bmlp model" in r.json()["detail"]
    assert s.console.loop.recognizer is rec
    assert s.http.get(f"{s.url}/api/settings").json()["threshold"] == 0.5


def test_docs_and_openapi(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    assert s.http.get(f"{s.url}/docs").status_code == 200
    paths = s.http.get(f"{s.url}/openapi.json").json()["paths"]
    assert {"/api/health", "/api/settings", "/api/camera.jpg"} <= set(paths)


def test_serves_built_web_client_when_present(serve, tmp_path) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "index.html").write_text("<html>grasp-web-client</html>")
    s = serve(web_dist=tmp_path)
    r = s.http.get(f"{s.url}/")
    assert r.status_code == 200 and "grasp-web-client" in r.text
    assert s.http.get(f"{s.url}/api/health").status_code == 200


def test_placeholder_page_without_web_client(serve, tmp_path) -> None:  # type: ignore[no-untyped-def]
    s = serve(web_dist=tmp_path / "missing")
    r = s.http.get(f"{s.url}/")
    assert r.status_code == 200 and "make web" in r.text


def test_camera_snapshot_is_jpeg(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    r = s.http.get(f"{s.url}/api/camera.jpg")
    assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
    assert r.content[:2] == b"\xff\xd8"


def test_mjpeg_stream_sends_jpeg_parts(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    with s.http.stream("GET", f"{s.url}/api/camera.mjpg", timeout=10) as r:
        assert r.headers["content-type"].startswith("multipart/x-mixed-replace")
        buf = b""
        for chunk in r.iter_bytes():
            buf += chunk
            if buf.count(b"--frame") >= 2:
                break
    part = buf.split(b"--frame")[1]
    assert b"Content-Type: image/jpeg" in part and b"\r\n\r\n\xff\xd8" in part


def _mjpeg_parts_until_end(s, limit: int = 400) -> int:  # type: ignore[no-untyped-def]
    """Reads the MJPEG stream; logs the session out after the first part; returns how
    many parts arrived in all (the stream must end by itself)."""
    parts = 0
    with s.http.stream("GET", f"{s.url}/api/camera.mjpg", timeout=10) as r:
        assert r.status_code == 200
        for chunk in r.iter_bytes():
            n = chunk.count(b"--frame")
            if n and parts == 0:
                assert s.http.post(f"{s.url}/api/logout").status_code == 204
            parts += n
            if parts > limit:
                break
    return parts


def test_mjpeg_stream_ends_after_logout(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve(camera_hz=30.0)
    s.auth.session_recheck_s = 0.05
    parts = _mjpeg_parts_until_end(s)
    # At 30 fps and a 50 ms re-check, a couple of frames at most after the logout.
    assert parts <= 10, f"{parts} MJPEG parts; the stream ignored the logout"


def test_hysteresis_and_dwell_are_settings_off_by_default(serve) -> None:  # type: ignore[no-untyped-def]
    s = serve()
    got = s.http.get(f"{s.url}/api/settings").json()
    assert got["hysteresis"] == 0.0 and got["dwell_frames"] == 1  # the paper's rule
    r = s.http.put(f"{s.url}/api/settings", json={"hysteresis": 0.05, "dwell_frames": 3})
    assert r.status_code == 200, r.text
    cfg = s.console.unit.config
    assert cfg.hysteresis == 0.05 and cfg.dwell_frames == 3
    for bad in ({"hysteresis": 0.7}, {"dwell_frames": 0}, {"dwell_frames": 2.5}):
        assert s.http.put(f"{s.url}/api/settings", json=bad).status_code == 422, bad
    assert s.console.unit.config.dwell_frames == 3
