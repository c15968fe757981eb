"""One object for authentication on one database: accounts, session tokens, one-time
login tokens, the control lease and the audit log."""

from __future__ import annotations

import collections
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import delete, select
from sqlalchemy.exc import IntegrityError

from core.errors import UserError
from server.auth.audit import AuditLog
from server.auth.lease import CONTROL_ROLES, ControlLease, LeaseState
from server.auth.models import AuthSecret, RevokedSession
from server.auth.tokens import SESSION_TTL_S, OneTimeTokens, SessionClaims, TokenSigner
from server.auth.users import UserStore, check_role, check_username
from server.db import Database, open_database

log = logging.getLogger(__name__)

SIGNING_SECRET = "session-signing-key"
#: Failed logins per username within ``THROTTLE_WINDOW_S`` before further tries wait.
THROTTLE_FAILURES = 5
THROTTLE_WINDOW_S = 300.0
THROTTLE_LOCK_S = 30.0


def load_or_create_secret(db: Database, name: str = SIGNING_SECRET) -> bytes:
    """The database's secret ``name``, generated (32 random bytes) on first use."""
    q = select(AuthSecret.value).where(AuthSecret.name == name)
    with db.session() as s:
        got = s.scalar(q)
    if got is None:
        try:
            with db.session() as s:
                s.add(AuthSecret(name=name, value=secrets.token_hex(32)))
            log.info("generated the %s for %s", name, db.url)
        except IntegrityError:  # another process made it first
            pass
        with db.session() as s:
            got = s.scalar(q)
    assert got is not None
    return bytes.fromhex(got)


@dataclass(frozen=True)
class Principal:
    """An authenticated user of one request or WebSocket."""

    username: str
    role: str
    session_id: str
    expires_at: float


class LoginRefused(Exception):
    """Wrong credentials (``throttled`` False) or too many failures (True)."""

    def __init__(self, message: str, *, throttled: bool = False, retry_after_s: float = 0.0):
        super().__init__(message)
        self.throttled = throttled
        self.retry_after_s = retry_after_s


class _Throttle:
    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._fails: dict[str, collections.deque[float]] = {}
        self._locked_until: dict[str, float] = {}

    def wait_s(self, key: str) -> float:
        with self._lock:
            return max(0.0, self._locked_until.get(key, 0.0) - self._clock())

    def failed(self, key: str) -> None:
        now = self._clock()
        with self._lock:
            q = self._fails.setdefault(key, collections.deque())
            q.append(now)
            while q and q[0] < now - THROTTLE_WINDOW_S:
                q.popleft()
            if len(q) >= THROTTLE_FAILURES:
                self._locked_until[key] = now + THROTTLE_LOCK_S
                q.clear()

    def succeeded(self, key: str) -> None:
        with self._lock:
            self._fails.pop(key, None)
            self._locked_until.pop(key, None)


class Auth:
    """Authentication for a console on ``db`` (already migrated)."""

    def __init__(
        self,
        db: Database,
        *,
        session_ttl_s: float = SESSION_TTL_S,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.db = db
        self.users = UserStore(db)
        self.audit = AuditLog(db)
        self.signer = TokenSigner(load_or_create_secret(db), ttl_s=session_ttl_s, clock=clock)
        self.one_time = OneTimeTokens(clock=clock)
        self.lease = ControlLease(
            on_change=self._lease_changed, clock=clock, holder_valid=self._may_hold
        )
        self._throttle = _Throttle(clock)
        self._clock = clock
        self._load_revocations()
        #: How often open WebSockets re-check their session (logout, disabled account).
        self.session_recheck_s = 5.0

    @classmethod
    def open(cls, url: str) -> Auth:
        """Open (and migrate) the database at ``url``."""
        return cls(open_database(url))

    def close(self) -> None:
        self.db.close()

    # -- sessions ----------------------------------------------------------------------
    def _session(self, username: str, role: str) -> tuple[str, Principal]:
        token, claims = self.signer.issue(username)
        return token, Principal(username, role, claims.session_id, claims.expires_at)

    def login(
        self, username: str, password: str, *, client: str | None = None
    ) -> tuple[str, Principal]:
        """A session token for valid credentials; ``LoginRefused`` otherwise. Both
        outcomes are audited."""
        key = username.lower()[:64]
        wait = self._throttle.wait_s(key)
        if wait > 0:
            self.audit.write("login.throttled", username[:64] or None, client=client)
            raise LoginRefused(
                f"too many failed logins; try again in {wait:.0f} s",
                throttled=True,
                retry_after_s=wait,
            )
        user = self.users.authenticate(username, password)
        if user is None:
            self._throttle.failed(key)
            self.audit.write("login.failure", username[:64] or None, client=client)
            raise LoginRefused("wrong username or password")
        self._throttle.succeeded(key)
        token, p = self._session(user.username, user.role)
        self.audit.write("login.success", user.username, client=client, method="password")
        return token, p

    def principal(self, token: str) -> Principal | None:
        """The enabled user a session token belongs to (role read fresh from the
        database, so a disabled account or a changed role takes effect at once)."""
        claims = self.signer.verify(token)
        if claims is None:
            return None
        role = self.users.active_role(claims.username)
        if role is None:
            return None
        return Principal(claims.username, role, claims.session_id, claims.expires_at)

    def logout(self, p: Principal, *, client: str | None = None) -> None:
        """Revoke the session, in memory and in the database (it stays revoked after a
        restart, until the token would have expired anyway)."""
        claims = SessionClaims(p.username, p.session_id, p.expires_at)
        self.signer.revoke(claims)
        now = self._clock()
        with self.db.session() as s:
            s.execute(delete(RevokedSession).where(RevokedSession.expires_at <= now))
            if s.get(RevokedSession, p.session_id) is None:
                s.add(
                    RevokedSession(
                        session_id=p.session_id, username=p.username, expires_at=p.expires_at
                    )
                )
        self.audit.write("logout", p.username, client=client)

    def _load_revocations(self) -> None:
        now = self._clock()
        q = select(RevokedSession).where(RevokedSession.expires_at > now)
        with self.db.session() as s:
            rows = s.scalars(q).all()
            for r in rows:
                self.signer.revoke(SessionClaims(r.username, r.session_id, r.expires_at))
        if rows:
            log.info("%d logged-out sessions stay revoked", len(rows))

    def _may_hold(self, username: str) -> bool:
        """Whether ``username`` is still an enabled account allowed to control: read
        from the database, so a ``grasp users disable`` in another process counts."""
        return self.users.active_role(username) in CONTROL_ROLES

    # -- one-time login (the demo) -----------------------------------------------------
    def issue_one_time(self, username: str) -> str:
        if self.users.active_role(username) is None:
            raise UserError(f"no enabled user {username!r}; add one with `grasp users add`")
        token = self.one_time.issue(username)
        self.audit.write("token.issue", username, ttl_s=self.one_time.ttl_s)
        return token

    def redeem_one_time(
        self, token: str, *, client: str | None = None
    ) -> tuple[str, Principal] | None:
        username = self.one_time.consume(token)
        if username is None:
            self.audit.write("login.failure", None, client=client, method="one-time token")
            return None
        role = self.users.active_role(username)
        if role is None:
            self.audit.write("login.failure", username, client=client, method="one-time token")
            return None
        session = self._session(username, role)
        self.audit.write("login.success", username, client=client, method="one-time token")
        return session

    def ensure_demo_user(self, username: str = "demo", role: str = "admin") -> str:
        """A local demo account (created with a random password nobody knows; it logs
        in only through one-time tokens). Returns its username."""
        check_username(username)
        check_role(role)
        got = self.users.get(username)
        if got is None:
            self.users.add(username, secrets.token_urlsafe(32), role)
            self.audit.write("user.add", None, user=username, role=role, by="grasp demo")
        elif got.disabled:
            raise UserError(
                f"the demo user {username!r} is disabled; enable it or remove the database"
            )
        return username

    # -- users -------------------------------------------------------------------------
    def add_user(self, username: str, password: str, role: str, *, by: str | None) -> None:
        self.users.add(username, password, role)
        self.audit.write("user.add", by, user=username, role=role)

    def disable_user(self, username: str, *, by: str | None) -> None:
        self.users.set_disabled(username, True)
        self.lease.drop_user(username)
        self.audit.write("user.disable", by, user=username)

    # -- lease -------------------------------------------------------------------------
    def _lease_changed(self, action: str, by: str, state: LeaseState) -> None:
        self.audit.write(action, by, holder=state.holder, pending=state.pending)
