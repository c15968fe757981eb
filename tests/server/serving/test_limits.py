"""Whose ``X-Forwarded-For`` the console believes: nobody's by default, the named
proxies' when configured (real app, real uvicorn on 127.0.0.1)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from server.app import ServerThread, create_app
from server.auth.service import ADDRESS_FAILURES, THROTTLE_FAILURES
from server.serving.limits import ServerLimits, check_proxy_addresses
from tests.server.auth.helpers import ACCOUNTS, make_auth
from tests.server.conftest import make_console

WRONG = "wrong-password"


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Callable[..., str]]:
    started: list[Any] = []

    def start(**limits: Any) -> str:
        console, _ = make_console()
        auth = make_auth(tmp_path / f"db{len(started)}")
        real = auth.users.authenticate
        # What is counted matters here, not Argon2's cost: wrong passwords fail at once.
        auth.users.authenticate = lambda u, p: None if p == WRONG else real(u, p)  # type: ignore[method-assign]
        server = ServerThread(
            create_app(console, auth=auth), host="127.0.0.1", port=0, limits=ServerLimits(**limits)
        )
        console.start()
        server.start()
        started.append((server, console, auth))
        return server.url

    yield start
    for server, console, auth in started:
        server.stop()
        console.stop()
        auth.close()


def _login(url: str, username: str, password: str, **kw: Any) -> int:
    transport = kw.pop("transport", None)
    with httpx.Client(transport=transport, timeout=30) as c:
        r = c.post(f"{url}/api/login", json={"username": username, "password": password}, **kw)
        return r.status_code


def test_spoofed_forwarded_addresses_do_not_dodge_the_throttle(serve: Callable[..., str]) -> None:
    url = serve()
    codes = [
        _login(url, f"u{i}", WRONG, headers={"X-Forwarded-For": f"203.0.113.{i}"})
        for i in range(ADDRESS_FAILURES + 1)
    ]
    assert codes[:ADDRESS_FAILURES] == [401] * ADDRESS_FAILURES
    assert codes[-1] == 429  # all of them came from 127.0.0.1, whatever they claimed


def test_a_spoofed_victim_address_does_not_lock_the_victim_out(serve: Callable[..., str]) -> None:
    url = serve()
    for _ in range(THROTTLE_FAILURES + 1):
        _login(url, "admin", WRONG, headers={"X-Forwarded-For": "127.0.0.2"})
    # The victim really is at 127.0.0.2 (another loopback address).
    victim = httpx.HTTPTransport(local_address="127.0.0.2")
    assert _login(url, "admin", ACCOUNTS["admin"][1], transport=victim) == 200


def test_a_named_proxy_is_believed(serve: Callable[..., str]) -> None:
    url = serve(forwarded_allow_ips=("127.0.0.1",))
    codes = [
        _login(url, f"u{i}", WRONG, headers={"X-Forwarded-For": f"203.0.113.{i}"})
        for i in range(ADDRESS_FAILURES + 1)
    ]
    assert codes == [401] * (ADDRESS_FAILURES + 1)  # each client behind it counted apart


def test_proxy_addresses_are_checked() -> None:
    assert check_proxy_addresses([" 10.0.0.5", "", "10.1.0.0/16", "::1"]) == (
        "10.0.0.5",
        "10.1.0.0/16",
        "::1",
    )
    with pytest.raises(ValueError, match="would trust every client"):
        check_proxy_addresses(["*"])
    with pytest.raises(ValueError, match="not an IP address or network"):
        check_proxy_addresses(["proxy.lan"])
    limits = ServerLimits(forwarded_allow_ips=("10.1.0.0/16",))
    assert limits.trusted_proxy("10.1.2.3") and not limits.trusted_proxy("10.2.0.1")
    assert not limits.trusted_proxy("not-an-address")
