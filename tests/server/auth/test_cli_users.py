import io
from pathlib import Path

import pytest

from grasp.cli import build_parser, main
from server.auth.service import Auth


def _db(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'console.db'}"


def _stdin(monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO(text))


def test_add_with_password_stdin_then_list_and_disable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    db = _db(tmp_path)
    _stdin(monkeypatch, "a long admin password\n")
    argv = ["users", "add", "alice", "--role", "admin", "--password-stdin", "--database", db]
    assert main(argv) == 0
    assert "added admin alice" in capsys.readouterr().out
    auth = Auth.open(db)
    try:
        assert auth.users.authenticate("alice", "a long admin password") is not None
        assert auth.users.authenticate("alice", "a long admin passwordX") is None
        assert auth.audit.entries()[0].action == "user.add"
    finally:
        auth.close()

    _stdin(monkeypatch, "another password\n")
    assert (
        main(["users", "add", "alice", "--role", "observer", "--password-stdin", "--database", db])
        == 2
    )
    assert "already exists" in capsys.readouterr().err

    assert main(["users", "list", "--database", db]) == 0
    out = capsys.readouterr().out
    assert "alice" in out and "admin" in out and "enabled" in out

    assert main(["users", "disable", "alice", "--database", db]) == 0
    capsys.readouterr()
    assert main(["users", "list", "--database", db]) == 0
    assert "disabled" in capsys.readouterr().out
    assert main(["users", "disable", "nobody", "--database", db]) == 2


@pytest.mark.parametrize(
    ("username", "password", "message"),
    [
        ("bob", "short\n", "too short"),
        ("Bob Smith", "long enough password\n", "invalid username"),
        ("bob", "", "nothing on standard input"),
    ],
)
def test_bad_input_is_a_one_line_user_error(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    username: str,
    password: str,
    message: str,
) -> None:
    _stdin(monkeypatch, password)
    db = _db(tmp_path)
    argv = ["users", "add", username, "--role", "operator", "--password-stdin", "--database", db]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0


def test_without_a_terminal_or_stdin_flag_it_says_what_to_do(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _stdin(monkeypatch, "piped but not asked for\n")
    assert main(["users", "add", "bob", "--role", "operator", "--database", _db(tmp_path)]) == 2
    assert "--password-stdin" in capsys.readouterr().err


def test_empty_database_list_says_how_to_add_the_first_admin(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["users", "list", "--database", _db(tmp_path)]) == 0
    assert "grasp users add NAME --role admin" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv", [["users"], ["users", "add"], ["users", "list"], ["users", "disable"]]
)
def test_help_has_examples(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    assert "examples:" in capsys.readouterr().out
