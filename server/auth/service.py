"""One object for authentication on one database: accounts, session tokens, one-time
login tokens, the control lease and the audit log."""

from __future__ import annotations

import logging
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sqlalchemy import delete, select
from sqlalchemy.exc import IntegrityError

from core.errors import UserError
from server.auth.audit import AuditLog, FailureAudit
from server.auth.lease import CONTROL_ROLES, ControlLease, LeaseState
from server.auth.models import AuthSecret, RevokedSession
from server.auth.throttle import HashGate, Throttle
from server.auth.tokens import SESSION_TTL_S, OneTimeTokens, SessionClaims, TokenSigner
from server.auth.users import UserStore, check_role, check_username
from server.db.engine import Database, open_database

if TYPE_CHECKING:
    from server.settings import ConsoleConfig

log = logging.getLogger(__name__)

SIGNING_SECRET = "session-signing-key"
#: Failed logins of one (client address, username) pair within ``THROTTLE_WINDOW_S``
#: before that pair waits ``THROTTLE_LOCK_S``: someone elsewhere guessing a password
#: cannot lock the account's owner out.
THROTTLE_FAILURES = 5
THROTTLE_WINDOW_S = 300.0
THROTTLE_LOCK_S = 30.0
#: Failed logins from one client address (any usernames) before it waits
#: ``ADDRESS_LOCK_S``: bounds username spraying.
ADDRESS_FAILURES = 20
ADDRESS_LOCK_S = 60.0
#: Password checks (Argon2) run one at a time; at most this many logins wait for their
#: turn, more are refused at once (429) without hashing.
HASH_QUEUE = 4
#: Of those places, how many one client address may hold (waiting or hashing); its
#: further logins are refused at once and count as failures of that address.
HASH_PER_ADDRESS = 1
#: How long a login waits for its turn to hash before it is refused (429).
HASH_WAIT_S = 5.0
#: Seconds the control lease's holder may have no control connection (closed the page,
#: lost the network) before the lease is released (config ``lease_absent_release_s``).
LEASE_ABSENT_RELEASE_S = 30.0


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


class Auth:
    """Authentication for a console on ``db`` (already migrated)."""

    def __init__(
        self,
        db: Database,
        *,
        session_ttl_s: float = SESSION_TTL_S,
        clock: Callable[[], float] = time.time,
        lease_absent_release_s: float = LEASE_ABSENT_RELEASE_S,
    ) -> None:
        self.db = db
        self.users = UserStore(db)
        self.audit = AuditLog(db)
        self.signer = TokenSigner(load_or_create_secret(db), ttl_s=session_ttl_s, clock=clock)
        self.one_time = OneTimeTokens(clock=clock)
        self.lease = ControlLease(
            on_change=self._lease_changed,
            clock=clock,
            holder_valid=self._may_hold,
            absent_release_s=lease_absent_release_s,
        )
        #: What refused logins write to the audit log (bounded).
        self.failures = FailureAudit(self.audit, clock)
        self._pair_throttle = Throttle(
            clock, failures=THROTTLE_FAILURES, window_s=THROTTLE_WINDOW_S, lock_s=THROTTLE_LOCK_S
        )
        self._address_throttle = Throttle(
            clock, failures=ADDRESS_FAILURES, window_s=THROTTLE_WINDOW_S, lock_s=ADDRESS_LOCK_S
        )
        self._hash_gate = HashGate(HASH_QUEUE, HASH_WAIT_S, per_key=HASH_PER_ADDRESS)
        self._clock = clock
        self._load_revocations()
        #: How often open WebSockets re-check their session (logout, disabled account).
        self.session_recheck_s = 5.0

    @classmethod
    def open(cls, url: str, *, lease_absent_release_s: float = LEASE_ABSENT_RELEASE_S) -> Auth:
        """Open (and migrate) the database at ``url``."""
        return cls(open_database(url), lease_absent_release_s=lease_absent_release_s)

    def close(self) -> None:
        self.db.close()

    # -- sessions ----------------------------------------------------------------------
    def _session(self, username: str, role: str) -> tuple[str, Principal]:
        token, claims = self.signer.issue(username)
        return token, Principal(username, role, claims.session_id, claims.expires_at)

    def _check_throttles(
        self, username: str, client: str | None, keys: list[tuple[Throttle, str]]
    ) -> None:
        """``LoginRefused`` (throttled) while any of ``keys`` is locked."""
        for throttle, key in keys:
            wait, first = throttle.wait_s(key)
            if wait > 0:
                if first:
                    self.failures.write("login.throttled", username[:64] or None, client=client)
                raise LoginRefused(
                    f"too many failed logins; try again in {max(1.0, wait):.0f} s",
                    throttled=True,
                    retry_after_s=wait,
                )

    def login(
        self, username: str, password: str, *, client: str | None = None
    ) -> tuple[str, Principal]:
        """A session token for valid credentials; ``LoginRefused`` otherwise. Both
        outcomes are audited (refusals within :class:`FailureAudit`'s bound)."""
        address = client or "-"
        pair = f"{address} {username.lower()[:64]}"
        self._check_throttles(
            username, client, [(self._address_throttle, address), (self._pair_throttle, pair)]
        )
        with self._hash_gate.turn(address) as mine:
            if not mine:
                # Counted against the address: a flood from one address locks that
                # address out after ADDRESS_FAILURES, and never the others.
                self._address_throttle.failed(address)
                raise LoginRefused(
                    "too many logins at once; try again in a moment",
                    throttled=True,
                    retry_after_s=1.0,
                )
            user = self.users.authenticate(username, password)
        if user is None:
            self._pair_throttle.failed(pair)
            self._address_throttle.failed(address)
            self.failures.write("login.failure", username[:64] or None, client=client)
            raise LoginRefused("wrong username or password")
        self._pair_throttle.succeeded(pair)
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
        """A session for a valid one-time token; None for an unknown, used or expired
        one (a failed login of ``client``'s address); ``LoginRefused`` (throttled) while
        that address is locked."""
        address = client or "-"
        self._check_throttles("", client, [(self._address_throttle, address)])
        username = self.one_time.consume(token)
        role = None if username is None else self.users.active_role(username)
        if username is None or role is None:
            self._address_throttle.failed(address)
            self.failures.write("login.failure", username, client=client, method="one-time token")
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
        note = {"note": state.note} if state.note else {}
        self.audit.write(action, by, holder=state.holder, pending=state.pending, **note)


def open_auth(config: ConsoleConfig) -> Auth:
    """The console's :class:`Auth` on ``config.database_url`` (the default SQLite folder is
    created on first use)."""
    from server.settings import DEFAULT_DATABASE, DEFAULT_DATABASE_URL

    if config.database_url == DEFAULT_DATABASE_URL:
        DEFAULT_DATABASE.parent.mkdir(parents=True, exist_ok=True)
    return Auth.open(config.database_url, lease_absent_release_s=config.lease_absent_release_s)
