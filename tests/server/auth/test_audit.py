"""What refused logins may write to the audit log: a bounded number of rows per window,
the rest counted in one summary row (injected clock)."""

from __future__ import annotations

from pathlib import Path

from server.auth.audit import FailureAudit
from tests.server.auth.helpers import make_auth


def test_failure_rows_are_bounded_per_window_and_the_rest_summarised(tmp_path: Path) -> None:
    auth = make_auth(tmp_path)
    try:
        now = [1000.0]
        failures = FailureAudit(auth.audit, lambda: now[0], rows=5, window_s=60.0)
        before = auth.audit.count()
        written = [failures.write("login.failure", None, client="x") for _ in range(9)]
        written.append(failures.write("login.throttled", "op", client="x"))
        assert written == [True] * 5 + [False] * 5
        assert auth.audit.count() - before == 5
        now[0] += 59.0  # same window
        assert not failures.write("login.failure", None, client="x")
        now[0] += 1.0  # the next one: the count first, then the row
        assert failures.write("login.failure", "op", client="y")
        newest, summary = auth.audit.entries(limit=2)
        assert (newest.action, newest.username) == ("login.failure", "op")
        assert summary.action == "audit.suppressed" and summary.detail is not None
        assert summary.detail["count"] == 6 and summary.detail["since"] == 1000.0
        assert summary.detail["actions"] == {"login.failure": 5, "login.throttled": 1}
        assert auth.audit.count() - before == 7
    finally:
        auth.close()
