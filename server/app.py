"""The FastAPI application factory and a uvicorn runner for a background thread.

The app is a thin shell around a :class:`~server.backend.ConsoleBackend`
(``server.runtime.console.Console`` in the product, small fakes in tests): routes read the
backend through the ``ConsoleDep`` dependency and never touch devices themselves.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import threading
from collections.abc import AsyncIterator
from pathlib import Path

import uvicorn
from fastapi import FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from server.auth.deps import CurrentUser
from server.auth.lease import LeaseState
from server.auth.service import Auth
from server.auth.web import install_one_time_login
from server.backend import ConsoleBackend
from server.serving.connections import limited_protocol
from server.serving.limits import MAX_BODY, ServerLimits
from server.wire.protocol import (
    PROTOCOL_VERSION,
    ReleaseAll,
)

log = logging.getLogger(__name__)


_NO_CLIENT = """<!doctype html><html><head><meta charset="utf-8"><title>Grasp Console</title>
</head><body><h1>Grasp Console</h1>
<p>The web client is not built. Run <code>make web</code> (or <code>make demo</code>),
then reload. The API is documented at <a href="/docs">/docs</a>.</p></body></html>"""


def _json_safe(v: object) -> object:
    """``v`` as JSON: non-finite floats and other objects become their text."""
    if isinstance(v, bool | int | str) or v is None:
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else str(v)
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    return str(v)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422 reply, made safe to serialise: the offending input is not echoed
    (it may be NaN, 1e400 or megabytes long), context values are text."""
    assert isinstance(exc, RequestValidationError)
    detail = [
        {
            "type": e.get("type"),
            "loc": _json_safe(e.get("loc", ())),
            "msg": str(e.get("msg", "invalid")),
            **({"ctx": _json_safe(e["ctx"])} if "ctx" in e else {}),
        }
        for e in exc.errors()
    ]
    return JSONResponse(status_code=422, content={"detail": detail})


def _install_api_docs(app: FastAPI) -> None:
    """``/openapi.json`` and ``/docs`` for logged-in users only: the API's shape is not
    for anyone who can reach the port."""

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(user: CurrentUser) -> JSONResponse:
        return JSONResponse(app.openapi())

    @app.get("/docs", include_in_schema=False)
    def docs(user: CurrentUser) -> HTMLResponse:
        return get_swagger_ui_html(openapi_url="/openapi.json", title=f"{app.title} API")


#: How often the app checks whether the control lease's holder has left.
LEASE_CHECK_S = 1.0


async def _release_absent_leases(auth: Auth) -> None:
    """Release the lease of a holder without a control connection (the lease also checks
    whenever it is read; this makes the release, its audit entry and the release-all
    happen on time when nobody is looking)."""
    while True:
        await asyncio.sleep(LEASE_CHECK_S)
        try:
            await run_in_threadpool(auth.lease.release_absent)  # audited: a DB write
        except Exception:
            log.exception("checking the control lease for an absent holder failed")


def create_app(backend: ConsoleBackend, *, auth: Auth, web_dist: Path | None = None) -> FastAPI:
    """The console's FastAPI app. Serves ``web_dist`` at ``/`` when it holds a build.

    Every API route and WebSocket needs a logged-in user of ``auth`` (docs/security.md);
    the static pages and the login endpoint do not."""
    from server.routes import auth as auth_routes
    from server.routes import (
        camera,
        control,
        health,
        recordings,
        settings,
        study,
        telemetry,
        viser_proxy,
    )

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        backend.hub.attach(asyncio.get_running_loop())
        expiry = asyncio.create_task(_release_absent_leases(auth))
        try:
            yield
        finally:
            expiry.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await expiry
            backend.hub.detach()
            viser_http = getattr(app.state, "viser_http", None)
            if viser_http is not None:
                await viser_http.aclose()

    app = FastAPI(
        title="Grasp Console",
        version=str(PROTOCOL_VERSION),
        description="Operator console for vision-assisted prosthetic grasping under shared "
        "control. Telemetry on /ws/telemetry, operator input on /ws/control, camera JPEGs "
        "on /ws/camera; see docs/protocol.md.",
        lifespan=lifespan,
        docs_url=None,  # served below, behind the login
        openapi_url=None,
        max_body_size=MAX_BODY,  # 413 beyond; smaller per route (docs/security.md)
    )
    app.state.console = backend
    app.state.auth = auth

    def release_keys_on_lease_change(action: str, by: str, state: LeaseState) -> None:
        # A new holder starts from rest: nothing the previous one held stays pressed.
        backend.control(ReleaseAll(type="release_all"), source=None)

    auth.lease.add_listener(release_keys_on_lease_change)
    app.add_exception_handler(RequestValidationError, _validation_error)
    install_one_time_login(app, auth)
    routers = (
        health,
        settings,
        telemetry,
        control,
        camera,
        auth_routes,
        study,
        recordings,
        viser_proxy,
    )
    for r in routers:
        app.include_router(r.router)
    _install_api_docs(app)
    if web_dist is not None and (Path(web_dist) / "index.html").is_file():
        app.mount("/", StaticFiles(directory=Path(web_dist), html=True), name="web")
    else:

        @app.get("/", include_in_schema=False)
        def index() -> HTMLResponse:
            return HTMLResponse(_NO_CLIENT)

    return app


#: Kernel send buffer per connection. Small enough that a slow client's backlog stays
#: well under a second of telemetry + camera, large enough for remote observers.
DEFAULT_SEND_BUFFER = 128 * 1024


class ServerThread:
    """Runs a uvicorn server for ``app`` on its own thread and event loop.

    The socket is bound in the constructor (``port`` is then the bound port, useful
    with port 0); ``start()`` returns once uvicorn serves; ``stop()`` shuts down
    gracefully and joins. ``limits``: connection caps, header and body timeouts, and
    the proxies whose forwarded headers are trusted (:mod:`server.serving`).
    """

    def __init__(
        self,
        app: FastAPI,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        send_buffer_bytes: int | None = DEFAULT_SEND_BUFFER,
        ssl_certfile: Path | None = None,
        ssl_keyfile: Path | None = None,
        limits: ServerLimits | None = None,
    ) -> None:
        limits = limits or ServerLimits()
        self._started = threading.Event()
        self._failed: BaseException | None = None
        proxies = list(limits.forwarded_allow_ips)
        config = uvicorn.Config(
            app,
            host=host,
            port=port,
            log_level="warning",
            lifespan="on",
            http=limited_protocol(limits),
            ws="websockets-sansio",
            ws_max_size=limits.ws_max_message,
            h11_max_incomplete_event_size=limits.max_header_bytes,
            # X-Forwarded-For / -Proto only from the proxies the config names: uvicorn's
            # default trusts 127.0.0.1, where anyone on this machine can claim any address.
            proxy_headers=bool(proxies),
            forwarded_allow_ips=proxies or [],
            timeout_graceful_shutdown=2,
            ssl_certfile=str(ssl_certfile) if ssl_certfile is not None else None,
            ssl_keyfile=str(ssl_keyfile) if ssl_keyfile is not None else None,
        )
        self.tls = ssl_certfile is not None
        if self.tls:
            config.load()  # builds the SSL context (bad files fail here)
        self._sock = config.bind_socket()
        if send_buffer_bytes is not None:
            # Inherited by accepted connections: bounds how much stale data the kernel
            # queues for a slow client before its sender blocks and starts skipping.
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, int(send_buffer_bytes))
        outer = self

        class _Server(uvicorn.Server):
            async def startup(self, sockets: list[socket.socket] | None = None) -> None:
                await super().startup(sockets=sockets)
                outer._started.set()

        self.server = _Server(config)
        self.host = host
        self.port = int(self._sock.getsockname()[1])
        self._thread = threading.Thread(target=self._run, name="uvicorn", daemon=True)

    def _run(self) -> None:
        try:
            self.server.run(sockets=[self._sock])
        except BaseException as e:  # reported by start()
            self._failed = e
        finally:
            self._started.set()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{'https' if self.tls else 'http'}://{host}:{self.port}"

    def start(self, timeout: float = 30.0) -> None:
        self._thread.start()
        if not self._started.wait(timeout):
            raise RuntimeError(f"web server did not start within {timeout} s")
        if self._failed is not None or not self.server.started:
            raise RuntimeError(f"web server failed to start on {self.url}: {self._failed}")

    def stop(self) -> None:
        self.server.should_exit = True
        if self._thread.is_alive():
            self._thread.join(10)
        self._sock.close()
