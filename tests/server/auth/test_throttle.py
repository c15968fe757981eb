"""Login throttling per (address, username) pair and per address, and password checks
one at a time, on a real account database."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest

from server.auth.service import ADDRESS_FAILURES, THROTTLE_FAILURES, Auth, LoginRefused
from tests.server.auth.helpers import ACCOUNTS, make_auth


@pytest.fixture
def auth(tmp_path: Path) -> Any:
    a = make_auth(tmp_path)
    yield a
    a.close()


def _fail(auth: Auth, username: str, client: str) -> LoginRefused:
    with pytest.raises(LoginRefused) as e:
        auth.login(username, "wrong-password", client=client)
    return e.value


def test_a_third_party_cannot_lock_the_admin_out(auth: Auth) -> None:
    for _ in range(THROTTLE_FAILURES + 3):
        _fail(auth, "admin", "203.0.113.9")
    assert _fail(auth, "admin", "203.0.113.9").throttled  # the attacker waits
    token, p = auth.login("admin", ACCOUNTS["admin"][1], client="127.0.0.1")
    assert p.username == "admin" and auth.principal(token) is not None


def test_one_address_cannot_spray_usernames_without_limit(auth: Auth) -> None:
    for i in range(ADDRESS_FAILURES):
        assert not _fail(auth, f"user{i}", "198.51.100.7").throttled
    refused = _fail(auth, "someone-else", "198.51.100.7")
    assert refused.throttled and refused.retry_after_s > 0
    # Throttled attempts are audited once per lock, not once per request.
    for _ in range(5):
        _fail(auth, "more", "198.51.100.7")
    actions = [e.action for e in auth.audit.entries(limit=50)]
    assert actions.count("login.throttled") == 1
    # Another address is not affected.
    assert not _fail(auth, "someone-else", "192.0.2.1").throttled


def test_password_checks_run_one_at_a_time(auth: Auth, monkeypatch: pytest.MonkeyPatch) -> None:
    real = auth.users.authenticate
    inside = 0
    most = 0
    lock = threading.Lock()
    first_in = threading.Event()
    overlap = threading.Event()

    def counting(username: str, password: str) -> Any:
        nonlocal inside, most
        with lock:
            inside += 1
            most = max(most, inside)
            if inside > 1:
                overlap.set()
        first_in.set()
        overlap.wait(0.3)  # give a second check the chance to overlap
        try:
            return real(username, password)
        finally:
            with lock:
                inside -= 1

    monkeypatch.setattr(auth.users, "authenticate", counting)
    errors: list[BaseException] = []

    def attempt(i: int) -> None:
        try:
            auth.login(f"x{i}", "wrong-password", client=f"10.0.0.{i}")
        except LoginRefused:
            pass
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=attempt, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors
    assert first_in.is_set() and most == 1
