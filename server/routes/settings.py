"""``GET``/``PUT /api/settings``."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.concurrency import run_in_threadpool

from core.errors import UserError
from server.auth.deps import AuthDep, CurrentUser, Writer
from server.routes.deps import ConsoleDep
from server.wire.protocol import Settings, SettingsUpdate

router = APIRouter(prefix="/api", tags=["settings"])


@router.get("/settings", response_model=Settings)
def get_settings(console: ConsoleDep, user: CurrentUser) -> Settings:
    """θ, mode, suspension time and model in force."""
    return console.get_settings()


@router.put(
    "/settings",
    response_model=Settings,
    responses={
        403: {"description": "observers may not change settings"},
        409: {"description": "valid but cannot be applied now; nothing changed"},
    },
)
async def put_settings(
    update: SettingsUpdate, console: ConsoleDep, user: Writer, auth: AuthDep
) -> Settings:
    """Change some settings; omitted fields keep their value. Invalid values → 422 and
    nothing changes. Switching the model reloads the recognizer before it takes over."""
    before = console.get_settings()
    try:
        after = await console.update_settings(update)
    except UserError as e:
        raise HTTPException(status_code=409, detail=str(e)) from None
    changed = {
        k: {"from": v, "to": getattr(after, k)}
        for k, v in before.model_dump().items()
        if getattr(after, k) != v
    }
    # The audit entry is committed (fsync) on the thread pool, not on the event loop.
    await run_in_threadpool(auth.audit.write, "settings.change", user.username, changed=changed)
    return after
