"""Console accounts in the ``users`` table: add, list, disable, check a password."""

from __future__ import annotations

import datetime as dt
import re
import threading
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from core.errors import UserError
from server.auth.passwords import check_password_policy, hash_password, verify_password
from server.auth.roles import ROLES
from server.db.engine import Database
from server.db.tables import User

USERNAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")
#: Password checks running at once (each Argon2 verification takes 64 MiB of memory):
#: a burst of logins queues here instead of exhausting memory.
_VERIFY_SLOTS = threading.BoundedSemaphore(4)


@dataclass(frozen=True)
class UserInfo:
    username: str
    role: str
    created_at: dt.datetime
    disabled: bool


def _info(u: User) -> UserInfo:
    return UserInfo(u.username, u.role, u.created_at, bool(u.disabled))


def check_username(username: str) -> str:
    if not USERNAME_RE.fullmatch(username):
        raise UserError(
            f"invalid username {username!r}: use 1-64 lower-case letters, digits, '.', '_' "
            "or '-', starting with a letter or digit"
        )
    return username


def check_role(role: str) -> str:
    if role not in ROLES:
        raise UserError(f"unknown role {role!r}; pick one of {', '.join(ROLES)}")
    return role


class UserStore:
    def __init__(self, db: Database) -> None:
        self.db = db

    def add(self, username: str, password: str, role: str) -> UserInfo:
        check_username(username)
        check_role(role)
        check_password_policy(password)
        user = User(username=username, password_hash=hash_password(password), role=role)
        try:
            with self.db.session() as s:
                s.add(user)
                s.flush()
                return _info(user)
        except IntegrityError:
            raise UserError(f"user {username!r} already exists; pick another name") from None

    def get(self, username: str) -> UserInfo | None:
        with self.db.session() as s:
            u = s.scalar(select(User).where(User.username == username))
            return None if u is None else _info(u)

    def active_role(self, username: str) -> str | None:
        """The role of an enabled user; None when unknown or disabled."""
        got = self.get(username)
        return None if got is None or got.disabled else got.role

    def list(self) -> list[UserInfo]:
        with self.db.session() as s:
            return [_info(u) for u in s.scalars(select(User).order_by(User.username))]

    def set_disabled(self, username: str, disabled: bool = True) -> UserInfo:
        with self.db.session() as s:
            u = s.scalar(select(User).where(User.username == username))
            if u is None:
                raise UserError(f"no user {username!r}; see `grasp users list`")
            u.disabled = disabled
            s.flush()
            return _info(u)

    def authenticate(self, username: str, password: str) -> UserInfo | None:
        """The user when the password matches and the account is enabled."""
        with self.db.session() as s:
            u = s.scalar(select(User).where(User.username == username))
            stored = None if u is None else u.password_hash
            info = None if u is None else _info(u)
        with _VERIFY_SLOTS:
            ok = verify_password(stored, password)
        if not ok or info is None or info.disabled:
            return None
        return info
