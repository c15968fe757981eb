import os
import sys
import threading
from pathlib import Path

import pytest

from core.errors import UserError
from server.auth import passwords
from server.auth.passwords import (
    PASSWORD_CHECK_NICE,
    check_password_policy,
    hash_password,
    needs_rehash,
    verify_password,
)
from server.auth.service import LoginRefused
from tests.server.auth.helpers import ACCOUNTS, make_auth


def test_hash_verifies_only_the_right_password() -> None:
    h = hash_password("correct horse battery")
    assert h.startswith("$argon2id$") and "correct" not in h
    assert verify_password(h, "correct horse battery")
    assert not verify_password(h, "correct horse batterY")
    assert not verify_password(h, "")
    assert not needs_rehash(h)


def test_same_password_gets_a_new_salt_each_time() -> None:
    assert hash_password("same password!") != hash_password("same password!")


def test_unknown_user_and_garbage_hash_never_verify() -> None:
    assert not verify_password(None, "not-a-password-of-anyone")  # the dummy hash's own
    assert not verify_password("not a hash", "whatever")
    assert not verify_password(hash_password("x" * 12), "x" * 5000)  # over the limit


@pytest.mark.parametrize("bad", ["short", " " * 12, "x" * 1025])
def test_password_policy(bad: str) -> None:
    with pytest.raises(UserError):
        check_password_policy(bad)
    check_password_policy("long enough pw")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread niceness: Linux")
def test_logins_check_passwords_on_one_thread_niced_above_the_process(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A login flood's Argon2 runs must not take CPU from the control path: the check
    runs on a thread PASSWORD_CHECK_NICE above the process, which itself is not niced."""
    process_nice = os.getpriority(os.PRIO_PROCESS, os.getpid())
    seen: list[tuple[int, int]] = []  # (thread id, its niceness) of each check
    real = passwords._hasher

    class Recording:
        def verify(self, h: str, password: str) -> bool:
            tid = threading.get_native_id()
            seen.append((tid, os.getpriority(os.PRIO_PROCESS, tid)))
            return real.verify(h, password)

    auth = make_auth(tmp_path / "db")
    try:
        monkeypatch.setattr(passwords, "_hasher", Recording())
        role, password = ACCOUNTS["op"]
        token, p = auth.login("op", password)
        assert token and p.username == "op" and p.role == role
        with pytest.raises(LoginRefused):
            auth.login("op", "not-the-password")
    finally:
        auth.close()
    expected = min(19, process_nice + PASSWORD_CHECK_NICE)
    assert [nice for _, nice in seen] == [expected, expected]
    assert len({tid for tid, _ in seen}) == 1  # one dedicated thread
    assert seen[0][0] != threading.get_native_id()
    assert os.getpriority(os.PRIO_PROCESS, os.getpid()) == process_nice  # the rest unchanged
    assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == process_nice
