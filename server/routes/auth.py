"""Login, logout, who am I, the control lease and the audit log.

``POST /api/login`` sets the session cookie and also returns the token for API clients
(``Authorization: Bearer ...``). See docs/security.md for the lease flow.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import APIRouter, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from server.auth.cookies import clear_session_cookie, set_session_cookie
from server.auth.deps import (
    Admin,
    AuthDep,
    Controller,
    CurrentUser,
    client_address,
)
from server.auth.lease import CONTROL_ROLES, LeaseError, LeaseState
from server.auth.roles import Role
from server.auth.service import LoginRefused, Principal
from server.serving.limits import MAX_LOGIN_BODY
from server.wire.protocol import MAX_INT

router = APIRouter(prefix="/api", tags=["auth"])


class LoginRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class Me(BaseModel):
    username: str
    role: Role
    expires_at: float = Field(description="session expiry, unix seconds")
    can_control: bool
    holds_lease: bool


class LoginResponse(Me):
    token: str = Field(description="session token for Authorization: Bearer")


class Lease(BaseModel):
    holder: str | None
    since: float | None = Field(description="when the holder got it, unix seconds")
    pending: str | None = Field(description="who has asked for it")
    you_hold: bool
    note: str | None = Field(
        None, description="why the lease changed by itself (its holder left), until it changes"
    )


class HandoverRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    to: str | None = Field(
        None, max_length=64, description="recipient; default: the pending requester"
    )


class AuditItem(BaseModel):
    id: int
    t: dt.datetime
    username: str | None
    action: str
    detail: dict[str, Any] | None


#: The models of these routes that the browser uses (``server.wire.tsgen`` generates them).
API_MODELS: tuple[type[BaseModel], ...] = (
    LoginRequest,
    Me,
    LoginResponse,
    Lease,
    HandoverRequest,
    AuditItem,
)

#: Literal type aliases of these routes exported to TypeScript.
API_ALIASES: dict[str, Any] = {"Role": Role}


def _me(p: Principal, auth: AuthDep) -> Me:
    # validated: a role outside ROLES (a hand-edited database) is an error, not sent on
    return Me.model_validate(
        {
            "username": p.username,
            "role": p.role,
            "expires_at": p.expires_at,
            "can_control": p.role in CONTROL_ROLES,
            "holds_lease": auth.lease.holds(p.username),
        }
    )


@router.post(
    "/login",
    response_model=LoginResponse,
    responses={
        401: {"description": "wrong credentials"},
        413: {"description": "body over 4 KiB"},
        429: {"description": "throttled"},
    },
    max_body_size=MAX_LOGIN_BODY,
)
def login(body: LoginRequest, request: Request, response: Response, auth: AuthDep) -> Any:
    """Check the password; set the session cookie and return the token."""
    try:
        token, p = auth.login(body.username, body.password, client=client_address(request))
    except LoginRefused as e:
        if e.throttled:
            raise HTTPException(
                status_code=429,
                detail=str(e),
                headers={"Retry-After": str(max(1, round(e.retry_after_s)))},
            ) from None
        raise HTTPException(status_code=401, detail=str(e)) from None
    set_session_cookie(response, token, p.expires_at, https=request.url.scheme == "https")
    return LoginResponse(**_me(p, auth).model_dump(), token=token)


@router.post("/logout", status_code=204)
def logout(user: CurrentUser, request: Request, auth: AuthDep) -> Response:
    """Revoke this session and clear the cookie."""
    auth.logout(user, client=client_address(request))
    response = Response(status_code=204)
    clear_session_cookie(response, https=request.url.scheme == "https")
    return response


@router.get("/me", response_model=Me)
def me(user: CurrentUser, auth: AuthDep) -> Me:
    """The logged-in user and role."""
    return _me(user, auth)


def _lease(state: LeaseState, user: Principal) -> Lease:
    return Lease(
        holder=state.holder,
        since=state.since,
        pending=state.pending,
        you_hold=state.holder == user.username,
        note=state.note,
    )


def _lease_call(user: Principal, fn: Any, *args: Any) -> Lease:
    try:
        return _lease(fn(*args), user)
    except LeaseError as e:
        raise HTTPException(status_code=e.status, detail=str(e)) from None


@router.get("/lease", response_model=Lease)
def get_lease(user: CurrentUser, auth: AuthDep) -> Lease:
    """Who holds the control lease and who has asked for it."""
    return _lease(auth.lease.state, user)


@router.post("/lease/request", response_model=Lease)
def request_lease(user: Controller, auth: AuthDep) -> Lease:
    """Take the lease when free; otherwise become the pending requester."""
    return _lease_call(user, auth.lease.request, user.username, user.role)


@router.post("/lease/release", response_model=Lease)
def release_lease(user: CurrentUser, auth: AuthDep) -> Lease:
    """Give the lease up (holder or admin; the pending requester gets it), or withdraw
    your own request."""
    return _lease_call(user, auth.lease.release, user.username, user.role)


@router.post("/lease/handover", response_model=Lease)
def handover_lease(body: HandoverRequest, user: Controller, auth: AuthDep) -> Lease:
    """Hand the lease to ``to`` (default: the pending requester); holder or admin."""
    target = body.to or auth.lease.state.pending
    to_role = auth.users.active_role(target) if target else None
    return _lease_call(user, auth.lease.handover, user.username, user.role, body.to, to_role)


@router.get("/audit", response_model=list[AuditItem])
def audit(
    user: Admin,
    auth: AuthDep,
    limit: int = Query(100, ge=1, le=1000),
    before_id: int | None = Query(
        None, ge=1, le=MAX_INT, description="page: entries older than this id"
    ),
    action: str | None = Query(None, max_length=64),
) -> list[AuditItem]:
    """The audit log, newest first (admins only)."""
    return [
        AuditItem(id=e.id, t=e.t, username=e.username, action=e.action, detail=e.detail)
        for e in auth.audit.entries(limit=limit, before_id=before_id, action=action)
    ]
