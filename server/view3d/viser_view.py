"""The console's Viser 3-D view: table, objects, arm, camera frustum, predicted target.

Built from the scene description in ``sim.scene`` (the same parts MuJoCo renders),
served by Viser on a loopback port that only the console's web server talks to: clients
load it at ``/viser/`` behind the login (``server/routes/viser_proxy.py``), viser's
WebSocket admits only that proxy (a per-start secret, :mod:`server.view3d.private_port`),
and its share links are disabled (:func:`disable_share_links`). It is updated
from the telemetry hub at a capped rate on its own thread, never from the control loop:

* the forearm follows the simulated reach (``pose()``, e.g.
  ``ReachDirector.forearm_pose``), the hand turns with the measured wrist angle, the
  fingers open/close with the gripper;
* the predicted target gets a halo whose opacity is its calibrated probability, green
  when it is at or above θ (autonomy may act), amber below and always in manual mode.

The view opens framed on the arm and the targets (:data:`CAMERA_PRESETS` ``overview``,
also what Viser's "reset view" returns to); the console page offers the presets as
buttons (it reloads its iframe with Viser's ``initialCameraPosition`` /
``initialCameraLookAt`` URL parameters, so a preset moves only that viewer's camera).
Viser's own control panel is minimized and its logo and share button hidden: the
console shows the same numbers.

Offline: the pinned viser wheel ships its web client prebuilt and, installed
non-editable, only checks that the build exists; :func:`sim.viewer.check_viser_offline`
refuses to start when viser would try to build (and download) its client instead.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from core.errors import UserError
from server.runtime.telemetry import Snapshot, TelemetryHub
from server.view3d.private_port import new_secret, require_secret
from sim.geometry import mat_to_quat
from sim.meshes import part_mesh, rgb255, uv_sphere
from sim.scene import CAMERA_FOVY_DEG
from sim.viewer import check_viser_offline

log = logging.getLogger(__name__)

Pose = tuple[np.ndarray, np.ndarray, float]  # camera position, viewing direction, roll

FOREARM_LENGTH = 0.26
FOREARM_RADIUS = 0.035
HALO_OK = (40, 200, 90)
HALO_LOW = (255, 170, 0)


# --------------------------------------------------------------------------- viewpoints

#: Camera presets (world metres, z up): position and the point looked at. Each frames the
#: seated user's forearm at every seat (y ≈ −0.8 m, z ≈ 1.1 m) and the whole target row on
#: the table (y ≈ −0.05 m, z = 0.75 m, x within ±0.26 m) in the console's small embedded
#: view, above the strip its bottom bar takes (``tests/server/view3d`` projects them).
#: ``overview`` is the default.
CAMERA_PRESETS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "overview": ((0.67, -1.75, 1.89), (0.0, -0.55, 0.99)),
    "behind user": ((0.0, -1.49, 1.7), (0.0, -0.55, 0.95)),
    "side": ((1.57, -0.63, 1.6), (0.0, -0.55, 0.89)),
    "top": ((0.0, -1.13, 3.67), (0.0, -0.55, 0.79)),
}
#: Vertical field of view of the default camera (Viser's own default is 75°).
CAMERA_FOV_DEG = 50.0


# --------------------------------------------------------------------------- geometry


def project(
    position: tuple[float, float, float],
    look_at: tuple[float, float, float],
    points: np.ndarray,
    *,
    fov_deg: float = CAMERA_FOV_DEG,
    aspect: float = 1.0,
) -> np.ndarray:
    """Where world ``points`` (N×3) land in the image of a camera at ``position`` looking
    at ``look_at`` with +z up and vertical field of view ``fov_deg``: N×3 of x and y in
    normalised device coordinates (−1…1 left→right, bottom→top) and the depth in metres
    (negative: behind the camera)."""
    pos = np.asarray(position, dtype=np.float64)
    fwd = np.asarray(look_at, dtype=np.float64) - pos
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = np.asarray(points, dtype=np.float64).reshape(-1, 3) - pos
    depth = d @ fwd
    t = math.tan(math.radians(fov_deg) / 2)
    return np.stack([(d @ right) / (depth * t * aspect), (d @ up) / (depth * t), depth], axis=1)


def forearm_frame(forward: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """3×3 rotation with columns forward, left, up for a forearm looking along
    ``forward``, rolled by ``roll_deg`` about it."""
    f = np.asarray(forward, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(f))
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"forward must be a non-zero 3-vector, got {forward!r}")
    f = f / n
    ref = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
    up = ref - f * float(f @ ref)
    up /= np.linalg.norm(up)
    left = np.cross(up, f)
    r = math.radians(roll_deg)
    up2 = math.cos(r) * up + math.sin(r) * left
    left2 = np.cross(up2, f)
    return np.stack([f, left2, up2], axis=1)


def halo_style(p_calibrated: float | None, threshold: float) -> tuple[tuple[int, int, int], float]:
    """Halo colour and opacity for a calibrated probability (0 opacity without one)."""
    if p_calibrated is None or not math.isfinite(p_calibrated):
        return HALO_LOW, 0.0
    p = max(0.0, min(1.0, float(p_calibrated)))
    return (HALO_OK if p >= threshold else HALO_LOW), 0.15 + 0.75 * p


# --------------------------------------------------------------------------- viser


def disable_share_links(server: Any) -> None:
    """Viser answers any client's share-link request by opening a public tunnel to the
    view; the console never publishes it: the request does nothing and the client's
    share button is hidden."""

    def refuse(verbose: bool = True) -> None:
        log.warning("refused a request for a public share link of the 3-D view")
        return None

    server.request_share_url = refuse
    with contextlib.suppress(Exception):
        server.gui.configure_theme(show_share_button=False)


#: The id of the toast Viser's web client raises by itself on a software WebGL renderer
#: (a machine without a GPU): in the console's small embedded view it covered half the
#: scene, and the console cannot act on it.
SOFTWARE_WEBGL_TOAST = "webgl-software-rendering"


def hide_software_webgl_toast(server: Any) -> None:
    """Each client that connects is told to close Viser's software-rendering toast: the
    client shows it before it connects, and Viser's own message for closing a
    notification closes it by its id."""
    from viser._messages import RemoveNotificationMessage

    def on_connect(client: Any) -> None:
        with contextlib.suppress(Exception):
            client._websock_connection.queue_message(
                RemoveNotificationMessage(SOFTWARE_WEBGL_TOAST)
            )

    server.on_client_connect(on_connect)


class ViserView:
    """See the module docstring. ``start()`` serves; ``stop()`` ends the thread and server."""

    camera_presets = CAMERA_PRESETS

    def __init__(
        self,
        hub: TelemetryHub[Snapshot],
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        rate_hz: float = 20.0,
        permutation: tuple[int, ...] = (0, 1, 2, 3),
        undefined: bool = False,
        pose: Callable[[], Pose | None] | None = None,
        server_factory: Callable[..., Any] | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.hub = hub
        self.host = host
        self.port = port
        self.period_s = 1.0 / rate_hz
        self.permutation = tuple(permutation)
        self.undefined = undefined
        self.pose = pose
        self._factory = server_factory
        self.server: Any = None
        #: Drawn at each start: only a client that sends it (the console's ``/viser/``
        #: proxy) may connect to viser's port (:mod:`server.view3d.private_port`).
        self.secret: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._slot_of_class: dict[int, int] = {}
        self._slot_pos: np.ndarray = np.zeros((0, 3))
        self.updates = 0
        self.messages = 0  # property changes sent to the viewers
        self._h: dict[str, Any] = {}
        self._sent: dict[tuple[str, str], Any] = {}

    @property
    def bound_port(self) -> int | None:
        return None if self.server is None else int(self.server.get_port())

    @property
    def url(self) -> str | None:
        if self.server is None:
            return None
        return f"http://{self.host}:{self.server.get_port()}"

    # -- scene ---------------------------------------------------------------------------
    def _build_scene(self) -> None:
        from sim import scene as S

        srv = self.server
        srv.scene.set_up_direction("+z")
        position, look_at = CAMERA_PRESETS["overview"]
        srv.initial_camera.position = position
        srv.initial_camera.look_at = look_at
        srv.initial_camera.fov = math.radians(CAMERA_FOV_DEG)
        srv.gui.configure_theme(show_logo=False, show_share_button=False)
        tx, ty = S.TABLE_SIZE[0] / 2, S.TABLE_SIZE[1] / 2
        top = S.Part(
            "box", (tx, ty, S.TABLE_THICKNESS / 2), (0, 0, S.TABLE_TOP_Z - S.TABLE_THICKNESS / 2)
        )
        v, f = part_mesh(top)
        srv.scene.add_mesh_simple("/table/top", v, f, color=(150, 115, 80))
        leg_h = (S.TABLE_TOP_Z - S.TABLE_THICKNESS) / 2
        for i, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
            leg = S.Part("box", (0.025, 0.025, leg_h), (sx * (tx - 0.05), sy * (ty - 0.05), leg_h))
            v, f = part_mesh(leg)
            srv.scene.add_mesh_simple(f"/table/leg{i}", v, f, color=(110, 85, 60))
        slots = S.slot_positions()
        self._slot_pos = slots
        classes = S.slot_classes(self.permutation, undefined=self.undefined)
        objects = S.scene_objects(self.permutation, undefined=self.undefined)
        for slot, (cls, obj) in enumerate(zip(classes, objects, strict=True)):
            if cls >= 0:
                self._slot_of_class[int(cls)] = slot
            for k, part in enumerate(obj.parts()):
                v, f = part_mesh(part)
                srv.scene.add_mesh_simple(
                    f"/objects/slot{slot}_{obj.name}/p{k}",
                    v + slots[slot].astype(np.float32),
                    f,
                    color=rgb255(part.rgba or obj.rgba),
                )
        sv, sf = uv_sphere()
        self._h["halo"] = srv.scene.add_mesh_simple(
            "/prediction/halo", sv * 0.09, sf, color=HALO_LOW, opacity=0.0, visible=False
        )
        self._h["arm"] = srv.scene.add_frame("/arm", show_axes=False)
        v, f = part_mesh(
            S.Part(
                "capsule",
                (FOREARM_RADIUS, FOREARM_LENGTH / 2),
                (-FOREARM_LENGTH / 2 - 0.02, 0.0, 0.0),
                quat=(0.70710678, 0.0, 0.70710678, 0.0),
            )
        )
        srv.scene.add_mesh_simple("/arm/forearm", v, f, color=(80, 80, 85))
        self._h["hand"] = srv.scene.add_frame("/arm/hand", show_axes=False)
        v, f = part_mesh(S.Part("box", (0.02, 0.045, 0.03), (0.0, 0.0, -0.05)))
        srv.scene.add_mesh_simple("/arm/hand/palm", v, f, color=(70, 70, 75))
        for side in ("left", "right"):
            self._h[side] = srv.scene.add_frame(f"/arm/hand/{side}", show_axes=False)
            v, f = part_mesh(S.Part("box", (0.03, 0.006, 0.022), (0.03, 0.0, -0.05)))
            srv.scene.add_mesh_simple(f"/arm/hand/{side}/finger", v, f, color=(60, 60, 60))
        # Viser frustums use OpenCV axes: +z forward, +x right, +y down.
        cv_axes = np.stack([[0, -1, 0], [0, 0, -1], [1, 0, 0]], axis=1).astype(np.float64)
        srv.scene.add_camera_frustum(
            "/arm/camera",
            fov=math.radians(CAMERA_FOVY_DEG),
            aspect=1.0,
            scale=0.08,
            color=(255, 140, 0),
            wxyz=mat_to_quat(cv_axes),
        )
        # The console page shows the same numbers; the panel would cover the scene: it
        # starts minimized, and the status sits in a closed folder (what a narrow iframe,
        # where Viser uses its bottom sheet, shows of it).
        with srv.gui.add_folder("Status", expand_by_default=False):
            self._h["status"] = srv.gui.add_markdown("waiting for the control loop")
        srv.gui.main_panel.minimize()

    # -- updates -----------------------------------------------------------------------------
    def _set(self, handle: str, prop: str, value: Any, atol: float = 0.0) -> None:
        """Set one property of a scene node, only when it changed: every message makes
        each viewer render a frame (Viser renders on demand), which on a machine without
        GPU rendering costs the console page's main thread tens of milliseconds; a scene
        at rest then sends nothing and is not redrawn. ``atol``: a numeric change smaller
        than this (too small to see) is not sent either."""
        key = (handle, prop)
        old = self._sent.get(key)
        if old is not None:
            a, b = np.asarray(old), np.asarray(value)
            same = (
                a.shape == b.shape and bool(np.allclose(a, b, rtol=0.0, atol=atol))
                if atol > 0 and a.dtype.kind in "fi" and b.dtype.kind in "fi"
                else np.array_equal(a, b)
            )
            if same:
                return
        self._sent[key] = value
        setattr(self._h[handle], prop, value)
        self.messages += 1

    def update(self, snap: Snapshot) -> None:
        """Move the arm and the prediction halo to ``snap`` (called at the capped rate)."""
        tick = snap.tick
        pose = self.pose() if self.pose is not None else None
        if pose is not None:
            pos, fwd, roll = pose
            self._set("arm", "position", np.asarray(pos, np.float64), atol=1e-4)  # 0.1 mm
            self._set("arm", "wxyz", mat_to_quat(forearm_frame(fwd, roll)), atol=1e-3)
        w = math.radians(float(tick.arm.wrist_deg))
        hand = np.array([math.cos(w / 2), math.sin(w / 2), 0.0, 0.0])
        self._set("hand", "wxyz", hand, atol=1e-3)  # about 0.1°
        gap = 0.008 if tick.arm.gripper_closed else 0.035
        self._set("left", "position", (0.0, gap, 0.0))
        self._set("right", "position", (0.0, -gap, 0.0))
        est = tick.estimate
        slot = None if est is None else self._slot_of_class.get(int(est.target))
        if est is None or slot is None:
            self._set("halo", "visible", False)
            text = "no prediction"
        else:
            # Green only where autonomy may act: never in manual mode.
            theta = math.inf if snap.mode == "manual" else snap.threshold
            color, opacity = halo_style(est.p_calibrated, theta)
            x, y, z = (float(c) for c in self._slot_pos[slot])
            self._set("halo", "position", (x, y, z + 0.06))
            self._set("halo", "color", color)
            self._set("halo", "opacity", float(opacity), atol=0.05)
            self._set("halo", "visible", True)
            rule = "manual: autonomy off" if snap.mode == "manual" else f"θ {snap.threshold:.2f}"
            text = f"**target** {est.target_name}  **p** {est.p_calibrated:.2f} ({rule})"
        self._set(
            "status",
            "content",
            f"{text}  \n**wrist** {tick.arm.wrist_deg:+.0f}°  "
            f"**gripper** {'closed' if tick.arm.gripper_closed else 'open'}  "
            f"**autonomy** {getattr(tick.autonomy.state, 'value', tick.autonomy.state)}",
        )
        self.updates += 1

    def _run(self) -> None:
        last_seq = -1
        while not self._stop.wait(self.period_s):
            got = self.hub.latest()
            if got is None or got[0] == last_seq:
                continue
            last_seq = got[0]
            try:
                self.update(got[1])
            except Exception:
                log.exception("3-D view update failed")

    def start(self) -> None:
        if self._factory is None:
            check_viser_offline("or pass --no-viser")
            import viser

            factory: Callable[..., Any] = viser.ViserServer
        else:
            factory = self._factory
        try:
            self.server = factory(host=self.host, port=self.port, verbose=False)
        except OSError as e:
            raise UserError(
                f"cannot start the 3-D view on {self.host}:{self.port} ({e}); "
                "pick another --viser-port or pass --no-viser"
            ) from None
        disable_share_links(self.server)
        self.secret = new_secret()
        require_secret(self.server, self.secret)
        with contextlib.suppress(Exception):
            hide_software_webgl_toast(self.server)
        self._build_scene()
        self._sent.clear()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="viser-view", daemon=True)
        self._thread.start()
        log.info("3-D view at %s", self.url)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        if self.server is not None:
            self.server.stop()
            self.server = None
        self.secret = None


def console_view(
    hub: Any, config: Any, forearm_pose: Callable[[], Pose | None] | None
) -> ViserView:
    """The console's 3-D view: loopback only (clients reach it through the console's
    ``/viser/`` proxy), fed from ``hub``. ``forearm_pose`` (simulated arm only) gives the
    arm's pose, the rest pose while it has none."""
    pose: Callable[[], Pose | None] | None = None
    if forearm_pose is not None:
        from hardware.sim_arm import rest_pose

        rest_pos, rest_fwd = rest_pose()
        source = forearm_pose

        def pose() -> Pose | None:
            got = source()
            return got if got is not None else (rest_pos, rest_fwd, 0.0)

    return ViserView(
        hub,
        host="127.0.0.1",  # never exposed: clients go through /viser/
        port=config.viser_port,
        rate_hz=config.viser_hz,
        permutation=tuple(config.devices.sim.permutation),
        undefined=config.devices.sim.undefined,
        pose=pose,
    )
