"""The control lease: at most one user may send control messages at a time.

Flow (docs/security.md):

- ``request(user)``: a free lease is granted at once; a held one records the request
  as *pending* (one at a time; a newer request replaces it).
- ``release(user)``: the holder (or an admin) gives the lease up; a pending request is
  granted then, otherwise the lease is free.
- ``handover(by, to)``: the holder (or an admin) hands the lease to ``to`` — by
  default the pending requester.

Only users whose role may control (:data:`CONTROL_ROLES`) can hold it. Every change is
reported to ``on_change(action, by, state)`` (the audit log and the loop's
release-all), outside the lock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

#: Roles that may hold the control lease; observers never do.
CONTROL_ROLES: frozenset[str] = frozenset({"admin", "clinician", "operator"})


class LeaseError(Exception):
    """A lease operation that is not allowed; ``status`` is the HTTP status to answer."""

    def __init__(self, message: str, status: int = 409) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class LeaseState:
    holder: str | None
    since: float | None
    pending: str | None


OnChange = Callable[[str, str, LeaseState], None]


class ControlLease:
    """Thread-safe; the web server and tests call it from any thread."""

    def __init__(
        self,
        *,
        on_change: OnChange | None = None,
        clock: Callable[[], float] = time.time,
        holder_valid: Callable[[str], bool] | None = None,
    ) -> None:
        self._lock = threading.Lock()
        #: Whether a user may still hold the lease (enabled, a control role); checked
        #: before the lease is read or changed, so an account disabled elsewhere (another
        #: process) loses the lease instead of blocking everyone.
        self._holder_valid = holder_valid
        self._holder: str | None = None
        self._since: float | None = None
        self._pending: str | None = None
        self._clock = clock
        self._listeners: list[OnChange] = [on_change] if on_change else []

    def add_listener(self, fn: OnChange) -> None:
        self._listeners.append(fn)

    def _state(self) -> LeaseState:
        return LeaseState(self._holder, self._since, self._pending)

    def _drop_invalid(self) -> None:
        if self._holder_valid is None:
            return
        with self._lock:
            names = [n for n in (self._holder, self._pending) if n is not None]
        for name in names:
            if not self._holder_valid(name):
                self.drop_user(name)

    @property
    def state(self) -> LeaseState:
        self._drop_invalid()
        with self._lock:
            return self._state()

    def holds(self, username: str) -> bool:
        with self._lock:
            return self._holder is not None and self._holder == username

    def _notify(self, action: str, by: str, state: LeaseState) -> None:
        for fn in list(self._listeners):
            fn(action, by, state)

    @staticmethod
    def _check_role(username: str, role: str) -> None:
        if role not in CONTROL_ROLES:
            raise LeaseError(f"{username} is an {role} and may not control the arm", 403)

    def request(self, username: str, role: str) -> LeaseState:
        """Take a free lease, or queue as the pending requester."""
        self._check_role(username, role)
        self._drop_invalid()
        with self._lock:
            if self._holder == username:
                return self._state()
            if self._holder is None:
                self._holder, self._since, self._pending = username, self._clock(), None
                action = "lease.grant"
            else:
                self._pending = username
                action = "lease.request"
            state = self._state()
        self._notify(action, username, state)
        return state

    def acquire_if_free(self, username: str, role: str) -> bool:
        """Take the lease only when nobody holds it; True when ``username`` holds it."""
        if role not in CONTROL_ROLES:
            return False
        self._drop_invalid()
        with self._lock:
            if self._holder is not None:
                return self._holder == username
            self._holder, self._since = username, self._clock()
            if self._pending == username:
                self._pending = None
            state = self._state()
        self._notify("lease.grant", username, state)
        return True

    def release(self, username: str, role: str) -> LeaseState:
        """The holder (or an admin) releases; a pending requester gets it."""
        self._drop_invalid()
        with self._lock:
            if self._holder is None:
                if self._pending == username:  # withdraw a request
                    self._pending = None
                    state = self._state()
                else:
                    raise LeaseError("nobody holds the control lease")
                action = "lease.withdraw"
            elif self._pending == username and self._holder != username:
                self._pending = None
                state = self._state()
                action = "lease.withdraw"
            elif self._holder != username and role != "admin":
                raise LeaseError(f"{self._holder} holds the control lease, not you", 403)
            else:
                nxt = self._pending
                self._holder = nxt
                self._since = self._clock() if nxt else None
                self._pending = None
                state = self._state()
                action = "lease.release"
        self._notify(action, username, state)
        return state

    def handover(self, username: str, role: str, to: str | None, to_role: str | None) -> LeaseState:
        """Hand the lease from its holder to ``to`` (default: the pending requester).
        ``to_role`` is the recipient's role (None: no such enabled user)."""
        self._drop_invalid()
        with self._lock:
            if self._holder != username and role != "admin":
                who = self._holder or "nobody"
                raise LeaseError(f"only the holder ({who}) or an admin can hand over", 403)
            target = to or self._pending
            if target is None:
                raise LeaseError("nobody has requested the lease; name a user to hand it to")
            if to_role is None:
                raise LeaseError(f"no enabled user {target!r}", 404)
            if to_role not in CONTROL_ROLES:
                raise LeaseError(f"{target} is an {to_role} and may not control the arm", 403)
            self._holder, self._since = target, self._clock()
            if self._pending == target:
                self._pending = None
            state = self._state()
        self._notify("lease.handover", username, state)
        return state

    def drop_user(self, username: str) -> None:
        """Forget ``username`` (disabled account): frees its lease or request."""
        with self._lock:
            changed = False
            if self._pending == username:
                self._pending, changed = None, True
            if self._holder == username:
                self._holder, self._since, changed = None, None, True
            state = self._state()
        if changed:
            self._notify("lease.revoke", username, state)
