"""Serving a recording's playback (``grasp replay FILE --serve``): the console's web app
with its login over a :class:`~server.recording.playback.PlaybackBackend`."""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path
from typing import Any

from core.errors import UserError

log = logging.getLogger(__name__)


def serve_playback(path: Path, config: Any, *, speed: float) -> int:
    """Play ``path`` at ``speed`` behind the console's web app until interrupted."""
    from server.app import ServerThread, create_app
    from server.auth.service import open_auth
    from server.recording.playback import PlaybackBackend

    backend = PlaybackBackend(
        path, speed=speed, camera_hz=config.camera_hz, jpeg_quality=config.jpeg_quality
    )
    auth = open_auth(config)
    app = create_app(backend, auth=auth, web_dist=config.web_dist)
    try:
        server = ServerThread(app, host=config.host, port=config.port)
    except OSError as e:
        auth.close()
        raise UserError(
            f"cannot listen on {config.host}:{config.port} ({e.strerror}); pick another --port"
        ) from None
    stop = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    try:
        server.start()
        backend.start()
        print(f"replay:   {server.url}/  ({backend.label}; Ctrl-C stops)", flush=True)
        stop.wait()
    except KeyboardInterrupt:
        print("stopping", flush=True)
    finally:
        server.stop()
        backend.stop()
        auth.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0
