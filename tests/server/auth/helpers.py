"""Real accounts on a real (temporary) SQLite database for tests that need a login.

The database is migrated and the accounts' passwords hashed once per test process
(a template file); each test gets its own copy, so nothing leaks between tests."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path
from typing import Any

from server.auth.deps import COOKIE
from server.auth.service import Auth
from server.db.engine import open_database, sqlite_url

#: username → (role, password) of the accounts every test database holds.
ACCOUNTS: dict[str, tuple[str, str]] = {
    "admin": ("admin", "admin-password-1"),
    "clin": ("clinician", "clinician-password-1"),
    "op": ("operator", "operator-password-1"),
    "op2": ("operator", "operator-password-2"),
    "obs": ("observer", "observer-password-1"),
}


@functools.cache
def _template() -> Path:
    folder = Path(tempfile.mkdtemp(prefix="grasp-auth-template-"))
    atexit.register(shutil.rmtree, folder, True)
    path = folder / "template.db"
    db = open_database(sqlite_url(path))
    auth = Auth(db)
    for name, (role, password) in ACCOUNTS.items():
        auth.users.add(name, password, role)
    with db.engine.connect() as conn:
        conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
    db.close()
    return path


def make_auth(folder: Path, **kw: Any) -> Auth:
    """An :class:`Auth` on ``folder/console.db``: a fresh copy of the template database
    the first time, the same database (same signing secret) after that. ``kw`` go to
    :class:`Auth` (e.g. an injected ``clock``)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "console.db"
    if not path.exists():
        shutil.copyfile(_template(), path)
    return Auth(open_database(sqlite_url(path)), **kw)


def browser_login(page: Any, url: str, token: str) -> None:
    """Give a Playwright page the session cookie for ``url``."""
    page.context.add_cookies([{"name": COOKIE, "value": token, "url": url}])


def login_token(auth: Auth, username: str) -> str:
    token, _ = auth.login(username, ACCOUNTS[username][1])
    return token


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}
