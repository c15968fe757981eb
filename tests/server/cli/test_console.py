from pathlib import Path

import pytest

from grasp.cli import build_parser, main


@pytest.mark.parametrize("argv", [["serve"], ["demo"], ["bench", "console"]])
def test_help_has_examples(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    assert "examples:" in capsys.readouterr().out


def test_demo_without_shipped_models_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["demo", "--checkpoints", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no trained bmlp model" in err


def test_bad_setting_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--threshold", "3"]) == 2
    assert "threshold" in capsys.readouterr().err


def test_missing_config_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "--config", str(tmp_path / "nope.toml")]) == 2
    assert "not found" in capsys.readouterr().err


def test_bench_rejects_bad_seconds(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "console", "--seconds", "0"]) == 2


def test_serve_runs_until_sigterm_and_stops_cleanly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    import os
    import signal
    import threading

    from server.runtime import assembly as console_mod
    from tests.server.conftest import make_console

    # A console on fake devices in this process (the product runs the loop in its own
    # process: tests/server/runtime/test_loop_process.py).
    monkeypatch.setenv("GRASP_LOOP_PROCESS", "false")
    console, _ = make_console()
    stopped = threading.Event()
    real_stop = console.stop

    def stop() -> None:
        real_stop()
        stopped.set()

    monkeypatch.setattr(console, "stop", stop)
    monkeypatch.setattr(console_mod, "build_console", lambda config: console)
    real_start = console.start

    def start(timeout: float = 60.0) -> None:
        real_start(timeout)
        os.kill(os.getpid(), signal.SIGTERM)  # handled: sets the stop event

    monkeypatch.setattr(console, "start", start)
    db = f"sqlite:///{tmp_path / 'console.db'}"
    assert main(["serve", "--port", "0", "--no-viser", "--database", db]) == 0
    assert stopped.is_set() and not console.loop.running
    assert "console:  http://127.0.0.1:" in capsys.readouterr().out
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
