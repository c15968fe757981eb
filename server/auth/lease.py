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

A holder who left: ``/ws/control`` reports each control connection of a user
(``connected`` / ``disconnected``). When the holder has had none for
``absent_release_s`` (since the last one closed, or since the grant if there was none),
the lease is released as by the holder (``lease.expire``; a pending requester gets it)
and :attr:`LeaseState.note` says so for :data:`NOTE_S`, or until an explicit change (a
user opening a control connection and taking the free lease keeps it, so they see why
it was free). The check runs whenever the lease is read or changed, and on
:meth:`release_absent` (the app calls it every second).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

#: How long :attr:`LeaseState.note` is shown after the lease was released by itself
#: (an explicit change clears it sooner; opening a control connection does not).
NOTE_S = 120.0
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
    #: Why the lease changed by itself (its holder left), until the next change.
    note: str | None = None


OnChange = Callable[[str, str, LeaseState], None]


class ControlLease:
    """Thread-safe; the web server and tests call it from any thread."""

    def __init__(
        self,
        *,
        on_change: OnChange | None = None,
        clock: Callable[[], float] = time.time,
        holder_valid: Callable[[str], bool] | None = None,
        absent_release_s: float | None = None,
    ) -> None:
        self._lock = threading.Lock()
        #: Seconds a holder may have no control connection before the lease is
        #: released (None or 0: never).
        self.absent_release_s = absent_release_s or None
        self._connections: collections.Counter[str] = collections.Counter()
        #: Since when the holder has had no control connection (None: it has one).
        self._alone_since: float | None = None
        self._note: str | None = None
        self._note_until = 0.0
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
        note = self._note if self._note is not None and self._clock() < self._note_until else None
        return LeaseState(self._holder, self._since, self._pending, note)

    def _set_holder(self, username: str | None) -> None:
        """Under the lock: ``username`` holds it from now (None: free)."""
        self._holder = username
        self._since = self._clock() if username is not None else None
        present = username is None or self._connections[username] > 0
        self._alone_since = None if present else self._since

    # -- control connections -----------------------------------------------------------
    def connected(self, username: str) -> None:
        """A control connection of ``username`` opened."""
        with self._lock:
            self._connections[username] += 1
            if username == self._holder:
                self._alone_since = None

    def disconnected(self, username: str) -> None:
        """A control connection of ``username`` closed."""
        with self._lock:
            self._connections[username] -= 1
            if self._connections[username] <= 0:
                del self._connections[username]
                if username == self._holder:
                    self._alone_since = self._clock()

    def release_absent(self) -> LeaseState | None:
        """Release the lease when its holder has had no control connection for
        ``absent_release_s``; the new state then, else None."""
        if self.absent_release_s is None:
            return None
        with self._lock:
            gone = self._holder
            since = self._alone_since
            now = self._clock()
            if gone is None or since is None or now - since < self.absent_release_s:
                return None
            nxt, self._pending = self._pending, None
            self._set_holder(nxt)
            self._note = (
                f"{gone}'s control lease was released: no control connection for "
                f"{now - since:.0f} s" + (f"; {nxt} has it now" if nxt else "")
            )
            self._note_until = now + NOTE_S
            state = self._state()
        self._notify("lease.expire", gone, state)
        return state

    def _refresh(self) -> None:
        self._drop_invalid()
        self.release_absent()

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
        self._refresh()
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
        self._refresh()
        with self._lock:
            if self._holder == username:
                return self._state()
            if self._holder is None:
                self._set_holder(username)
                self._pending = None
                self._note = None
                action = "lease.grant"
            else:
                self._pending = username
                self._note = None
                action = "lease.request"
            state = self._state()
        self._notify(action, username, state)
        return state

    def acquire_if_free(self, username: str, role: str) -> bool:
        """Take the lease only when nobody holds it; True when ``username`` holds it."""
        if role not in CONTROL_ROLES:
            return False
        self._refresh()
        with self._lock:
            if self._holder is not None:
                return self._holder == username
            self._set_holder(username)
            if self._pending == username:
                self._pending = None
            state = self._state()
        self._notify("lease.grant", username, state)
        return True

    def release(self, username: str, role: str) -> LeaseState:
        """The holder (or an admin) releases; a pending requester gets it."""
        self._refresh()
        with self._lock:
            if self._holder is None:
                if self._pending == username:  # withdraw a request
                    self._pending = None
                    self._note = None
                    state = self._state()
                else:
                    raise LeaseError("nobody holds the control lease")
                action = "lease.withdraw"
            elif self._pending == username and self._holder != username:
                self._pending = None
                self._note = None
                state = self._state()
                action = "lease.withdraw"
            elif self._holder != username and role != "admin":
                raise LeaseError(f"{self._holder} holds the control lease, not you", 403)
            else:
                nxt = self._pending
                self._set_holder(nxt)
                self._pending = None
                self._note = None
                state = self._state()
                action = "lease.release"
        self._notify(action, username, state)
        return state

    def handover(self, username: str, role: str, to: str | None, to_role: str | None) -> LeaseState:
        """Hand the lease from its holder to ``to`` (default: the pending requester).
        ``to_role`` is the recipient's role (None: no such enabled user)."""
        self._refresh()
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
            self._set_holder(target)
            self._note = None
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
                self._set_holder(None)
                self._note, changed = None, True
            state = self._state()
        if changed:
            self._notify("lease.revoke", username, state)
