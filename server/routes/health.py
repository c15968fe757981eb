"""``GET /api/health``."""

from __future__ import annotations

from fastapi import APIRouter
from starlette.requests import HTTPConnection

from server.auth.deps import CurrentUser
from server.routes.deps import ConsoleDep
from server.wire.protocol import Health

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health)
def health(console: ConsoleDep, user: CurrentUser, conn: HTTPConnection) -> Health:
    """Loop rate, overruns, device health, model and uptime; degraded, with the reason in
    ``warnings``, while the console's recording cannot write (a read-only or full
    folder, a file that failed)."""
    h = console.health()
    rec = getattr(conn.app.state, "recording", None)
    problem = None if rec is None else rec.problem()
    if problem is None:
        return h
    return h.model_copy(
        update={
            "status": "degraded" if h.status == "ok" else h.status,
            "warnings": [*h.warnings, f"not recording: {problem}"],
        }
    )
