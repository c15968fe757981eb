import threading
import urllib.request
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from server.runtime.telemetry import Snapshot, snapshot_hub
from server.view3d import viser_view as vv
from sim.geometry import quat_to_mat
from tests.server._fakes import make_snapshot


@pytest.fixture
def no_client_build(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Viser must never try to build its client (it would run Node and download)."""
    from viser import _client_autobuild

    calls: list[str] = []
    monkeypatch.setattr(_client_autobuild, "ensure_client_is_built", lambda: calls.append("x"))
    return calls


class _Signalling(vv.ViserView):
    def __init__(self, *a, **kw) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*a, **kw)
        self.updated = threading.Event()

    def update(self, snap: Snapshot) -> None:
        super().update(snap)
        self.updated.set()


@pytest.fixture
def view(no_client_build: list[str]) -> Iterator[_Signalling]:
    hub = snapshot_hub()
    v = _Signalling(
        hub,
        port=0,
        rate_hz=50.0,
        pose=lambda: (np.array([0.0, -0.5, 1.0]), np.array([0, 1, -0.3]), 5.0),
    )
    v.start()
    yield v
    v.stop()


def test_serves_prebuilt_client_and_follows_the_hub(view: _Signalling) -> None:
    assert view.url is not None
    assert urllib.request.urlopen(view.url, timeout=10).status == 200
    assert set(view._slot_of_class) == {0, 1, 2, 3}
    view.hub.publish(make_snapshot(1))
    assert view.updated.wait(10)
    halo = view._h["halo"]
    assert halo.visible
    # target class 1 (p = 0.9 ≥ θ = 0.5): green, nearly opaque, above its slot
    assert tuple(halo.color) == vv.HALO_OK and halo.opacity == pytest.approx(0.825)
    slot = view._slot_of_class[1]
    assert np.allclose(np.asarray(halo.position)[:2], view._slot_pos[slot][:2])
    assert np.allclose(view._h["arm"].position, [0.0, -0.5, 1.0])


def test_low_probability_and_no_estimate(view: _Signalling) -> None:
    snap = make_snapshot(2)
    est = replace(snap.tick.estimate, p_calibrated=0.2)  # type: ignore[type-var]
    view.update(replace(snap, tick=replace(snap.tick, estimate=est)))  # type: ignore[arg-type]
    halo = view._h["halo"]
    assert tuple(halo.color) == vv.HALO_LOW and halo.opacity == pytest.approx(0.3)
    view.update(make_snapshot(3, estimate=False))
    assert not halo.visible


def test_manual_mode_halo_is_never_green(view: _Signalling) -> None:
    """In manual mode autonomy never acts, so a confident target is not shown as one."""
    snap = make_snapshot(2)
    view.update(replace(snap, mode="manual"))
    halo = view._h["halo"]
    assert tuple(halo.color) == vv.HALO_LOW and halo.visible
    assert "autonomy off" in view._h["status"].content
    view.update(snap)
    assert tuple(halo.color) == vv.HALO_OK


def test_halo_style() -> None:
    assert vv.halo_style(None, 0.5) == (vv.HALO_LOW, 0.0)
    assert vv.halo_style(0.5, 0.5)[0] == vv.HALO_OK
    assert vv.halo_style(0.49, 0.5)[0] == vv.HALO_LOW
    assert vv.halo_style(2.0, 0.5)[1] == pytest.approx(0.9)


def test_forearm_frame_is_a_rotation_looking_forward() -> None:
    r = vv.forearm_frame(np.array([0.0, 2.0, -1.0]), 30.0)
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.allclose(r[:, 0], np.array([0.0, 2.0, -1.0]) / np.sqrt(5))
    q = vv.mat_to_quat(r)
    assert np.allclose(quat_to_mat(q), r, atol=1e-9)
    with pytest.raises(ValueError):
        vv.forearm_frame(np.zeros(3))


def test_part_meshes_cover_every_geom() -> None:
    from sim import scene as S

    for obj in (*S.DEFINED_TARGETS, *S.UNDEFINED_TARGETS):
        for part in obj.parts():
            v, f = vv.part_mesh(part)
            assert v.ndim == 2 and v.shape[1] == 3 and f.max() < len(v)
    v, _ = vv.part_mesh(S.Part("box", (0.1, 0.2, 0.3), (1.0, 0.0, 0.0)))
    assert np.allclose(v.min(axis=0), [0.9, -0.2, -0.3]) and np.allclose(
        v.max(axis=0), [1.1, 0.2, 0.3]
    )


def test_opens_framed_on_the_arm_and_targets_with_the_panel_minimized(
    view: _Signalling,
) -> None:
    from sim.scene import slot_positions

    cam = view.server.initial_camera
    position, look_at = vv.CAMERA_PRESETS["overview"]
    assert np.allclose(cam.position, position) and np.allclose(cam.look_at, look_at)
    assert cam.fov == pytest.approx(np.radians(vv.CAMERA_FOV_DEG))
    # Every preset sees both the forearm's seat and the target row in front of it.
    seat = np.array([0.0, -0.78, 1.1])
    for name, (pos, at) in vv.CAMERA_PRESETS.items():
        fwd = np.asarray(at) - np.asarray(pos)
        fwd /= np.linalg.norm(fwd)
        for point in (seat, *slot_positions()):
            ray = point - np.asarray(pos)
            angle = np.degrees(np.arccos(ray @ fwd / np.linalg.norm(ray)))
            assert angle < vv.CAMERA_FOV_DEG / 2, (name, point, angle)


#: The console's embedded view (web/src/style.css): the iframe's width and height, of which
#: Viser's bottom bar takes the lowest 96 px, at 1280×720 and 768×1024.
EMBEDDED = {"laptop": (320, 258 + 96), "tablet": (343, 260 + 96)}
VISER_BAR_PX = 96


def _arm_and_targets() -> np.ndarray:
    """The forearm (hand end and elbow end, 0.3 m apart) at each seat, aimed at the row,
    and each target's left, right and top."""
    from sim.scene import SEATS, slot_positions

    slots = slot_positions()
    side, up = np.array([0.05, 0.0, 0.0]), np.array([0.0, 0.0, 0.22])
    points = [slots - side, slots + side, slots + up]
    for seat in SEATS:
        hand = np.asarray(seat, dtype=float)
        fwd = slots.mean(axis=0) - hand
        fwd /= np.linalg.norm(fwd)
        points.append(np.stack([hand, hand - 0.3 * fwd]))
    return np.concatenate(points)


@pytest.mark.parametrize("size", list(EMBEDDED))
@pytest.mark.parametrize("preset", list(vv.CAMERA_PRESETS))
def test_every_preset_frames_the_arm_and_the_whole_row_in_the_embedded_view(
    preset: str, size: str
) -> None:
    """Projected through the preset's camera, the arm at every seat and every target lie
    inside the part of the image that the console shows: in from the sides and the top,
    and above Viser's bottom bar."""
    w, h = EMBEDDED[size]
    pos, at = vv.CAMERA_PRESETS[preset]
    q = vv.project(pos, at, _arm_and_targets(), aspect=w / h)
    bottom = -1.0 + 2.0 * VISER_BAR_PX / h  # the bar's top edge in device coordinates
    assert (q[:, 2] > 0).all(), "behind the camera"
    x, y = q[:, 0], q[:, 1]
    assert (np.abs(x) < 0.9).all(), f"cut off at a side: x {x.min():.2f}…{x.max():.2f}"
    assert (y < 0.9).all(), f"cut off at the top: y max {y.max():.2f}"
    assert (y > bottom + 0.05).all(), f"under the bar: y min {y.min():.2f}"
    # Not a speck: the scene spans a good part of the image.
    assert np.ptp(q[:, 0]) > 0.4, f"too far away: x span {np.ptp(q[:, 0]):.2f}"


def test_project_matches_a_camera_looking_along_y() -> None:
    q = vv.project((0, 0, 0), (0, 1, 0), np.array([[0, 2, 0], [1, 1, 0], [0, 1, 1]]), fov_deg=90)
    assert np.allclose(q, [[0, 0, 2], [1, 0, 1], [0, 1, 1]])


def test_viser_software_rendering_toast_is_closed_for_each_client() -> None:
    from viser._messages import RemoveNotificationMessage

    sent: list[object] = []
    callbacks: list[object] = []

    class Conn:
        def queue_message(self, msg: object) -> None:
            sent.append(msg)

    class Client:
        _websock_connection = Conn()

    class Server:
        def on_client_connect(self, cb: object) -> object:
            callbacks.append(cb)
            return cb

    vv.hide_software_webgl_toast(Server())
    assert len(callbacks) == 1
    callbacks[0](Client())  # type: ignore[operator]
    assert len(sent) == 1 and isinstance(sent[0], RemoveNotificationMessage)
    assert sent[0].uuid == "webgl-software-rendering"


def test_a_scene_at_rest_sends_nothing_and_a_turned_wrist_only_the_hand(
    view: _Signalling,
) -> None:
    """Each property sent makes every viewer render a frame: unchanged ones are not sent."""
    snap = make_snapshot(2)
    view.update(snap)
    sent = view.messages
    assert sent > 0
    view.update(make_snapshot(2))  # the same state again, as a later tick at rest
    assert view.messages == sent
    arm = replace(snap.tick.arm, wrist_deg=snap.tick.arm.wrist_deg + 10.0)
    view.update(replace(snap, tick=replace(snap.tick, arm=arm)))  # type: ignore[arg-type]
    assert view.messages == sent + 2  # the hand's turn and the status line
