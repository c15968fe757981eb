"""``grasp demo`` prints a one-time login link that works once."""

import os
import re
import signal
from pathlib import Path
from typing import Any

import httpx
import pytest

from grasp.cli import main
from server.auth.service import Auth


def test_demo_prints_a_one_time_login_url(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from server.runtime import assembly as console_mod
    from tests.server.conftest import make_console

    console, _ = make_console()
    monkeypatch.setattr(console_mod, "build_console", lambda config: console)
    seen: dict[str, Any] = {}
    issue = Auth.issue_one_time

    def issue_and_try(self: Auth, username: str) -> str:
        token = issue(self, username)
        # The server is up when the link is made: use it twice, then stop the demo.
        url = re.search(r"console:\s+(\S+)", capsys.readouterr().out)
        assert url is not None
        seen["console"] = url.group(1)
        first = httpx.get(f"{url.group(1)}?token={token}")
        seen["first"] = first.status_code
        seen["me"] = httpx.get(f"{url.group(1)}api/me", cookies=first.cookies).json()
        seen["second"] = httpx.get(f"{url.group(1)}?token={token}").status_code
        seen["token"] = token
        os.kill(os.getpid(), signal.SIGTERM)
        return token

    monkeypatch.setattr(Auth, "issue_one_time", issue_and_try)
    db = f"sqlite:///{tmp_path / 'console.db'}"
    assert main(["demo", "--port", "0", "--no-viser", "--database", db]) == 0
    out = capsys.readouterr().out
    assert f"log in:   {seen['console']}?token={seen['token']}" in out
    assert seen["console"].startswith("http://127.0.0.1:")
    assert seen["first"] == 303 and seen["second"] == 401
    assert seen["me"]["username"] == "demo" and seen["me"]["role"] == "admin"
