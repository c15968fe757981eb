"""``GET``/``PUT /api/settings``; the run folders the console can switch to (``GET
/api/settings/runs``, ``PUT /api/settings/run``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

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


# ------------------------------------------------------------------- run folders


class RunInfo(BaseModel):
    """One run folder under ``runs_dir`` the console can switch to."""

    name: str
    kind: str
    classes: list[str]
    adapted_from: str | None = Field(description="the run it was adapted from (grasp adapt)")
    model_card: bool = Field(description="the folder has a MODEL_CARD.md")
    eval_accuracy: float | None = Field(description="accuracy on its evaluation recordings")
    eval_ece: float | None = Field(description="ECE of p̂ on its evaluation recordings")


class Runs(BaseModel):
    """``GET /api/settings/runs``."""

    runs_dir: str
    active: str | None = Field(description="the run in use; null: the shipped model")
    model: str = Field(description="head kind of the recognizer in use")
    runs: list[RunInfo]


class RunChoice(BaseModel):
    """``PUT /api/settings/run``: a run folder's name, or null for the shipped model."""

    model_config = ConfigDict(extra="forbid", strict=True)

    run: str | None = Field(max_length=128)


def _runs_dir(console: Any) -> Path:
    config = getattr(console, "config", None)
    if config is None or getattr(config, "runs_dir", None) is None:
        raise HTTPException(status_code=409, detail="this console runs no run folders")
    return Path(config.runs_dir)


@router.get("/settings/runs", response_model=Runs)
async def get_runs(console: ConsoleDep, user: CurrentUser) -> Runs:
    """The run folders under the configured ``runs_dir`` the model picker offers."""
    from server.runtime.runs import list_runs

    root = _runs_dir(console)
    found = await run_in_threadpool(list_runs, root)
    return Runs(
        runs_dir=str(root),
        active=getattr(console, "run", None),
        model=console.get_settings().model,
        runs=[RunInfo(**r) for r in found],
    )


@router.put(
    "/settings/run",
    response_model=Settings,
    responses={
        403: {"description": "observers may not change the model"},
        409: {"description": "the run cannot be loaded, or a study session runs; nothing changed"},
    },
)
async def put_run(
    choice: RunChoice, console: ConsoleDep, user: Writer, auth: AuthDep, request: Request
) -> Settings:
    """Switch the recognizer to a run folder under ``runs_dir`` (``null``: back to the
    shipped model). Audited (``model.switch``) and recorded (``/settings`` names the run)."""
    before = getattr(console, "run", None)
    if choice.run == before:
        return console.get_settings()
    held = _held_by_session(request)
    if held is not None:
        await run_in_threadpool(
            auth.audit.write,
            "settings.refused",
            user.username,
            wanted={"run": choice.run},
            reason=held,
        )
        raise HTTPException(status_code=409, detail=held)
    select = getattr(console, "select_run", None)
    if select is None:
        raise HTTPException(status_code=409, detail="this console cannot switch its model")
    _runs_dir(console)
    kind_before = console.get_settings().model
    try:
        after = await select(choice.run)
    except UserError as e:
        raise HTTPException(status_code=409, detail=str(e)) from None
    recording = getattr(request.app.state, "recording", None)
    if recording is not None:  # the switch is in the file even if no tick follows it
        recording.on_settings()
    await run_in_threadpool(
        auth.audit.write,
        "model.switch",
        user.username,
        run={"from": before, "to": choice.run},
        model={"from": kind_before, "to": after.model},
    )
    return after
