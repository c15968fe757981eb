"""Password hashing with Argon2id (argon2-cffi's recommended parameters).

Every hash and check runs on one dedicated thread at a raised niceness
(:data:`PASSWORD_CHECK_NICE`; Linux, where niceness is per thread): a login flood then
takes CPU time only when nothing of normal priority wants it, so the web process's event
loop (which stamps and forwards control messages) and the control loop keep theirs. The
callers wait for the result; how many may wait is the login gate's business
(``server.auth.throttle.HashGate``).
"""

from __future__ import annotations

import concurrent.futures
import logging
import os
import sys
import threading
from collections.abc import Callable
from typing import ParamSpec, TypeVar

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from core.errors import UserError

log = logging.getLogger(__name__)

#: Shortest password ``grasp users add`` accepts.
MIN_PASSWORD_LENGTH = 10
MAX_PASSWORD_LENGTH = 1024
#: Niceness of the password thread above the process's (capped at 19). Raising it needs
#: no privilege; it applies to that thread only and to the threads Argon2 starts from it.
PASSWORD_CHECK_NICE = 10

_T = TypeVar("_T")
_P = ParamSpec("_P")


def _raise_niceness() -> None:
    """The password thread's initializer: niceness +PASSWORD_CHECK_NICE, this thread only."""
    if not sys.platform.startswith("linux"):
        return  # elsewhere PRIO_PROCESS names a whole process, not a thread
    tid = threading.get_native_id()
    try:
        base = os.getpriority(os.PRIO_PROCESS, os.getpid())
        os.setpriority(os.PRIO_PROCESS, tid, min(19, base + PASSWORD_CHECK_NICE))
    except OSError as e:
        log.warning("password checks run at normal priority: %s", e)


_thread = concurrent.futures.ThreadPoolExecutor(
    max_workers=1, thread_name_prefix="password-check", initializer=_raise_niceness
)


def _on_password_thread(fn: Callable[_P, _T], *args: _P.args, **kwargs: _P.kwargs) -> _T:
    """``fn(*args, **kwargs)`` on the password thread; the caller waits for it."""
    return _thread.submit(fn, *args, **kwargs).result()


_hasher = PasswordHasher()
# Verified against when the user does not exist, so that a wrong username costs as long
# as a wrong password (no user enumeration by timing).
_DUMMY_HASH = _hasher.hash("not-a-password-of-anyone")


def check_password_policy(password: str) -> None:
    """``UserError`` when ``password`` is too short, too long or blank."""
    if len(password) < MIN_PASSWORD_LENGTH:
        raise UserError(f"password too short: use at least {MIN_PASSWORD_LENGTH} characters")
    if len(password) > MAX_PASSWORD_LENGTH:
        raise UserError(f"password too long: use at most {MAX_PASSWORD_LENGTH} characters")
    if not password.strip():
        raise UserError("password is blank; choose one with visible characters")


def hash_password(password: str) -> str:
    """An Argon2id hash string (salt and parameters included)."""
    return _on_password_thread(_hasher.hash, password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """True when ``password`` matches ``password_hash``. ``None`` (no such user) costs
    one verification too and is always False."""
    if len(password) > MAX_PASSWORD_LENGTH:
        return False
    return _on_password_thread(_verify, password_hash, password)


def _verify(password_hash: str | None, password: str) -> bool:
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def needs_rehash(password_hash: str) -> bool:
    """True when the hash was made with weaker parameters than the current ones."""
    try:
        return _hasher.check_needs_rehash(password_hash)
    except InvalidHashError:
        return True
