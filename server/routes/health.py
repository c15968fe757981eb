"""``GET /api/health``."""

from __future__ import annotations

from fastapi import APIRouter

from server.auth.deps import CurrentUser
from server.routes.deps import ConsoleDep
from server.wire.protocol import Health

router = APIRouter(prefix="/api", tags=["health"])


@router.get("/health", response_model=Health)
def health(console: ConsoleDep, user: CurrentUser) -> Health:
    """Loop rate, overruns, device health, model and uptime."""
    return console.health()
