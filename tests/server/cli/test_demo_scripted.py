"""``grasp demo --scripted-run N --exit-after-run --record DIR`` in a world of its own
(``--background``, ``--lighting``, ``--corrupt``): the console makes the reaches, records
them and stops by itself: how recordings for adaptation are made without a browser."""

from __future__ import annotations

from pathlib import Path

import pytest

from grasp.cli import main
from server.recording.reader import messages, read_records


@pytest.mark.slow
def test_demo_records_a_scripted_run_in_another_world_and_exits(tmp_path: Path) -> None:
    code = main(
        [
            "demo",
            "--no-viser",
            "--port",
            "0",
            "--database",
            f"sqlite:///{tmp_path / 'db.sqlite'}",
            "--record",
            str(tmp_path / "rec"),
            "--scripted-run",
            "2",
            "--run-seed",
            "3",
            "--exit-after-run",
            "--background",
            "bg4",
            "--lighting",
            "0.5",
            "--corrupt",
            "jpeg:5",
        ]
    )
    assert code == 0
    (path,) = sorted((tmp_path / "rec").glob("run-*.mcap"))
    meta = read_records(path).metadata["grasp"]
    assert "background='bg4'" in meta["devices"]
    assert "lighting=0.5" in meta["devices"] and "'jpeg:5'" in meta["devices"]
    reaches = [m.decoded for m in messages(path, topics={"/reach"})]
    positions = {r["run_position"] for r in reaches if r["active"]}
    assert positions == {0, 1} and all(r["run_length"] == 2 for r in reaches if r["active"])
    assert not reaches[-1]["active"]  # it ran to the end of the run, then stopped
    assert any(m.topic == "/camera" for m in messages(path, topics={"/camera"}))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--exit-after-run"], "--exit-after-run needs --scripted-run"),
        (["--scripted-run", "0"], "--scripted-run takes 1 to 100"),
    ],
)
def test_demo_refuses_a_bad_scripted_run(
    tmp_path: Path, args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    db = f"sqlite:///{tmp_path / 'db.sqlite'}"
    assert main(["demo", "--no-viser", "--port", "0", "--database", db, *args]) == 2
    assert message in capsys.readouterr().err


def test_demo_refuses_an_unknown_corruption(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["demo", "--corrupt", "fog:2"])
    assert "NAME:SEVERITY" in capsys.readouterr().err
