"""Auth state that must hold across processes and restarts: it lives in the database,
not in one process's memory. Two ``Auth`` objects on one database file stand for the
console and a ``grasp users`` command (each has its own memory, like two processes)."""

from __future__ import annotations

from pathlib import Path

from server.auth.service import Auth
from server.db.engine import sqlite_url
from tests.server.auth.helpers import ACCOUNTS, make_auth


def test_logged_out_token_stays_revoked_after_a_restart(tmp_path: Path) -> None:
    auth = make_auth(tmp_path)
    token, p = auth.login("op", ACCOUNTS["op"][1])
    other, _ = auth.login("op", ACCOUNTS["op"][1])
    auth.logout(p)
    assert auth.principal(token) is None
    auth.close()
    restarted = Auth.open(sqlite_url(tmp_path / "console.db"))
    try:
        assert restarted.principal(token) is None
        assert restarted.principal(other) is not None  # only that session was revoked
    finally:
        restarted.close()


def test_disabling_the_holder_in_another_process_frees_the_lease(tmp_path: Path) -> None:
    console = make_auth(tmp_path)
    cli = Auth.open(sqlite_url(tmp_path / "console.db"))
    try:
        assert console.lease.acquire_if_free("op", "operator")
        cli.disable_user("op", by="admin")  # frees the lease only in the CLI's memory
        assert console.lease.state.holder is None
        assert console.lease.request("op2", "operator").holder == "op2"
        actions = [e.action for e in console.audit.entries(limit=10)]
        assert "lease.revoke" in actions
    finally:
        cli.close()
        console.close()
