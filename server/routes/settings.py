"""``GET``/``PUT /api/settings``."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request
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
        409: {
            "description": "valid but cannot be applied now (a study session runs, or the "
            "model cannot be loaded); nothing changed"
        },
    },
)
async def put_settings(
    update: SettingsUpdate,
    console: ConsoleDep,
    user: Writer,
    auth: AuthDep,
    request: Request,
) -> Settings:
    """Change some settings; omitted fields keep their value. Invalid values → 422 and
    nothing changes. Switching the model reloads the recognizer before it takes over.
    While a study session runs on this console, a change of mode, θ, model or the other
    autonomy settings is refused (409): it would make the session a protocol deviation
    (docs/study.md)."""
    before = console.get_settings()
    wanted = {
        k: v for k, v in update.model_dump(exclude_none=True).items() if getattr(before, k) != v
    }
    if wanted:
        held = _held_by_session(request)
        if held is not None:
            await run_in_threadpool(
                auth.audit.write, "settings.refused", user.username, wanted=wanted, reason=held
            )
            raise HTTPException(status_code=409, detail=held)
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


def _held_by_session(request: Request) -> str | None:
    """Why the settings cannot change now: the study session running on this console
    (None when none runs). The session's mode and the θ, model and autonomy settings in
    force when it started are its protocol; changing them part-way would mix two
    conditions in one session time."""
    study: Any = getattr(request.app.state, "study", None)
    sid = None if study is None else study.running_session_id
    if sid is None:
        return None
    try:
        s = study.session(sid, events=False)
        what = f"study session {s.participant_code} #{s.ordinal + 1} ({s.mode} control)"
    except UserError:
        what = f"study session {sid}"
    return (
        f"{what} is running: mode, θ, model and override hold stay as the session started "
        f"them, so its time follows the protocol. Stop the session to change them (with "
        f"fewer than six marks it is incomplete: redo it); STOP still halts the arm."
    )
