"""Login throttling per (address, username) pair and per address, and password checks
one at a time, on a real account database."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from server.auth.audit import FAILURE_ROWS
from server.auth.service import (
    ADDRESS_FAILURES,
    HASH_QUEUE,
    HASH_WAIT_S,
    THROTTLE_FAILURES,
    Auth,
    LoginRefused,
)
from tests.server.auth.helpers import ACCOUNTS, make_auth

FLOOD = "198.51.100.66"
ELSEWHERE = "192.0.2.44"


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


def _attempt(auth: Auth, username: str, client: str) -> LoginRefused:
    try:
        auth.login(username, "wrong-password", client=client)
    except LoginRefused as e:
        return e
    raise AssertionError("a wrong password logged in")


@pytest.fixture
def stuck_check(auth: Auth, monkeypatch: pytest.MonkeyPatch) -> Iterator[threading.Event]:
    """Password checks of usernames ``flood*`` hang until the yielded event is set (one
    Argon2 run that takes its time); everyone else's run normally."""
    real = auth.users.authenticate
    release = threading.Event()

    def check(username: str, password: str) -> Any:
        if username.startswith("flood"):
            release.wait(30)
            return None
        return real(username, password)

    monkeypatch.setattr(auth.users, "authenticate", check)
    try:
        yield release
    finally:
        release.set()


def test_a_flood_from_one_address_leaves_room_for_another(
    auth: Auth, stuck_check: threading.Event
) -> None:
    with ThreadPoolExecutor(HASH_QUEUE + 2) as pool:
        hashing = pool.submit(_attempt, auth, "flood0", FLOOD)
        # The flood's further logins are refused at once (they would otherwise fill the
        # queue for HASH_WAIT_S and turn everyone else away).
        for i in range(1, HASH_QUEUE + 2):
            refused = pool.submit(_attempt, auth, f"flood{i}", FLOOD).result(HASH_WAIT_S / 2)
            assert refused.throttled and "at once" in str(refused)
        legit = pool.submit(auth.login, "op", ACCOUNTS["op"][1], client=ELSEWHERE)
        stuck_check.set()
        token, p = legit.result(30)
        assert p.username == "op" and auth.principal(token) is not None
        assert not hashing.result(30).throttled


def test_logins_refused_for_capacity_count_against_their_address(
    auth: Auth, stuck_check: threading.Event
) -> None:
    with ThreadPoolExecutor(2) as pool:
        hashing = pool.submit(_attempt, auth, "flood0", FLOOD)
        for i in range(ADDRESS_FAILURES):
            refused = pool.submit(_attempt, auth, f"flood{i + 1}", FLOOD).result(HASH_WAIT_S / 2)
            assert "at once" in str(refused)
        locked = _attempt(auth, "flood-next", FLOOD)
        assert locked.throttled and "too many failed logins" in str(locked)
        assert locked.retry_after_s > 30
        stuck_check.set()
        hashing.result(30)
    assert auth.login("op", ACCOUNTS["op"][1], client=ELSEWHERE)[1].username == "op"


def test_junk_one_time_tokens_are_throttled_per_address(auth: Auth) -> None:
    for _ in range(ADDRESS_FAILURES):
        assert auth.redeem_one_time("junk", client=FLOOD) is None
    with pytest.raises(LoginRefused) as e:
        auth.redeem_one_time("junk", client=FLOOD)
    assert e.value.throttled and e.value.retry_after_s > 0
    link = auth.issue_one_time("op")
    with pytest.raises(LoginRefused):  # not even a valid link from the locked address
        auth.redeem_one_time(link, client=FLOOD)
    assert auth.redeem_one_time(link, client=ELSEWHERE) is not None


def test_refused_logins_from_many_addresses_write_a_bounded_number_of_rows(auth: Auth) -> None:
    before = auth.audit.count()
    for i in range(3 * FAILURE_ROWS):
        assert auth.redeem_one_time("junk", client=f"10.9.{i // 250}.{i % 250}") is None
    assert auth.audit.count() - before == FAILURE_ROWS
