"""``grasp dataset from-recordings``: frames labelled from a recording's own channels
(reach target, study action, grasp moment), with provenance; the rest left out and
counted; the result read back by the dataset reader the training code uses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from core.frame import Frame
from grasp.cli import main
from hardware.base import ArmState, ServoCommand
from server.recording.dataset import GraspRule, from_recordings
from server.recording.writer import McapWriter
from server.runtime.telemetry import Snapshot
from server.wire.protocol import NO_REACH, Reach
from sim.dataset import load_split, read_manifest
from tests.server._fakes import FakeTick

CLASSES = ("bottle", "box", "mug", "ball")
RULE = GraspRule(window_s=0.5)  # 15 ticks
TARGETS = [
    {"index": 0, "name": "bottle", "grasp_angle_deg": 0.0},
    {"index": 1, "name": "box", "grasp_angle_deg": 90.0},
    {"index": 2, "name": "mug", "grasp_angle_deg": 45.0},
    {"index": 3, "name": "ball", "grasp_angle_deg": -45.0},
]


def _tick(i: int, *, wrist: float = 0.0, closed: bool = False) -> FakeTick:
    t = 100.0 + i / 30.0
    rgb = np.full((64, 64, 3), i, dtype=np.uint8)  # the tick number, read back below
    return FakeTick(
        index=i,
        t=t,
        frame=Frame(rgb=rgb, t=t, source="test", index=i),
        estimate=None,
        command=ServoCommand(wrist_deg=wrist, gripper_closed=closed),
        arm=ArmState(wrist_deg=wrist, wrist_cmd_deg=wrist, gripper_closed=closed, t=t),
    )


def _reach(target: int, position: int) -> Reach:
    return Reach(
        active=True,
        target=target,
        target_name=CLASSES[target],
        run_position=position,
        run_length=2,
    )


def write_recording(path: Path, *, classes: tuple[str, ...] = CLASSES) -> Path:
    """Ticks 0-99: a scripted run (mug 10-19, ball 20-29), nothing (30-39), a study
    session (start 40, mark 50, undo 55, mark 60, stop 70), a grasp at 44° (gripper
    closes at tick 85), a grasp at 22.5° (half-way between
    two grasp angles, closes at 99)."""
    w = McapWriter(
        path,
        camera_format="png",
        metadata={"class_names": json.dumps(list(classes)), "targets": json.dumps(TARGETS)},
    )
    w.start()
    study = {40: "start", 50: "mark", 55: "undo", 60: "mark", 70: "stop"}
    for i in range(100):
        reach = NO_REACH
        if 10 <= i < 20:
            reach = _reach(2, 0)
        elif 20 <= i < 30:
            reach = _reach(3, 1)
        wrist, closed = 0.0, False
        if 75 <= i < 90:
            wrist, closed = 44.0, i >= 85
        elif i >= 90:
            wrist, closed = 22.5, i >= 99
        tick = _tick(i, wrist=wrist, closed=closed)
        if i in study:
            data: dict[str, object] = {}
            if study[i] == "start":
                data = {"permutation": [2, 0, 1]}  # bottle on N3, mug on N1, box on N2
            elif study[i] == "undo":
                data = {"undoes": 3, "kind": "mark"}
            w.event(
                "/study",
                {"session_id": 1, "kind": study[i], "t": 0.0, "data": data},
                log_ns=w.wall_ns(tick.t),
            )
        w.tick(Snapshot(tick=tick, class_names=classes, threshold=0.5, mode="shared", reach=reach))
    w.close()
    return path


def _tick_of(rgb: np.ndarray) -> int:
    return int(rgb[0, 0, 0])


def test_frames_are_labelled_from_the_recording_with_their_provenance(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "lab-1.mcap")
    manifest = from_recordings([rec], tmp_path / "ds", rule=RULE, progress=False)
    assert manifest["source"] == "recordings" and manifest["class_names"] == list(CLASSES)
    assert list(manifest["splits"]) == ["lab-1"]
    split = load_split(tmp_path / "ds", "lab-1")
    lab = split.labels
    ticks = [_tick_of(split.frames[i]) for i in range(len(split))]
    by_tick = {t: i for i, t in enumerate(ticks)}
    source = {t: str(lab["label_source"][i]) for t, i in by_tick.items()}
    target = {t: int(lab["target"][i]) for t, i in by_tick.items()}

    # the scripted run: each reach's target, one trial per reach
    assert all(source[t] == "reach" and target[t] == 2 for t in range(10, 20))
    assert all(source[t] == "reach" and target[t] == 3 for t in range(20, 30))
    assert lab["trial"][by_tick[10]] == lab["trial"][by_tick[19]] != lab["trial"][by_tick[20]]
    # the study: action 1 is the object on N1 (the mug), then after the mark N2 (the
    # box); the undo goes back to the mug; the second mark moves on to the box again
    assert all(source[t] == "study" for t in range(40, 70))
    assert [target[t] for t in (40, 49)] == [2, 2]
    assert [target[t] for t in (50, 54)] == [1, 1]
    assert [target[t] for t in (55, 59)] == [2, 2]
    assert [target[t] for t in (60, 69)] == [1, 1]
    # the grasp at 44°: the mug, for the 0.5 s (15 ticks) before the close
    assert all(source[t] == "grasp" and target[t] == 2 for t in range(70, 86))
    # not labelled: before and between the sources, after the first grasp's close while
    # the gripper stays closed, and the whole grasp at 22.5°, far from every grasp angle
    left = set(range(100)) - set(ticks)
    assert left == set(range(10)) | set(range(30, 40)) | set(range(86, 100))
    assert split.info["left_out"] == {
        "no reach, study action or grasp names a target": 10 + 10 + 4,
        "grasp refused: the wrist is far from every grasp angle": 10,
    }
    assert split.info["label_sources"] == {"reach": 20, "study": 30, "grasp": 16}
    # provenance of every frame: file, channel, log time (increasing)
    assert set(lab["recording"]) == {str(rec)}
    assert set(lab["channel"]) == {"/camera"}
    assert np.all(np.diff(lab["log_time_ns"]) > 0)
    # trials are contiguous runs, as the dataset reader expects
    sizes = [len(range(*s.indices(len(split)))) for _, s in split.trials()]
    assert sizes == [10, 10, 10, 5, 5, 10, 16]
    assert read_manifest(tmp_path / "ds")["left_out"] == split.info["left_out"]


def test_grasp_rule_refuses_a_wrist_far_from_every_angle_or_between_two() -> None:
    angles = {0: 0.0, 1: 90.0, 2: 45.0, 3: -45.0}
    rule = GraspRule()
    assert rule.label(44.0, angles) == (2, "grasp")
    assert rule.label(-50.0, angles) == (3, "grasp")
    assert rule.label(67.0, angles)[0] is None  # 22° from box and mug: far from both
    k, why = GraspRule(max_offset_deg=30.0).label(67.0, angles)
    assert k is None and "too close" in why
    k, why = rule.label(10.0, {0: 0.0, 1: 5.0})  # two classes' angles 5° apart
    assert k is None and "too close" in why
    assert rule.label(10.0, {})[0] is None


def test_sources_can_be_chosen(tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "r.mcap")
    manifest = from_recordings(
        [rec], tmp_path / "ds", sources=("grasp",), rule=RULE, progress=False
    )
    assert manifest["splits"]["r"]["label_sources"] == {"grasp": 16}


def test_cli_prints_the_counts_and_refuses_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = write_recording(tmp_path / "a.mcap")
    b = write_recording(tmp_path / "b.mcap")
    args = ["dataset", "from-recordings", str(a), str(b), "--grasp-window", "0.5"]
    assert main([*args, "--out", str(tmp_path / "ds")]) == 0
    out = capsys.readouterr().out
    assert "a: 66 frames in 7 reaches (grasp 16, reach 20, study 30); 34 left out" in out
    assert "left out 68 frames without a trustworthy label" in out
    assert sorted(read_manifest(tmp_path / "ds")["splits"]) == ["a", "b"]
    # an existing dataset is not overwritten without --overwrite
    code = main(["dataset", "from-recordings", str(a), "--out", str(tmp_path / "ds")])
    assert code == 2 and "--overwrite" in capsys.readouterr().err
    # not a recording, a missing file, a file given twice, another set of classes
    (tmp_path / "x.mcap").write_bytes(b"not mcap")
    for files, message in (
        ([tmp_path / "x.mcap"], "not an MCAP recording"),
        ([tmp_path / "missing.mcap"], "no recording at"),
        ([a, a], "given twice"),
        (
            [a, write_recording(tmp_path / "c.mcap", classes=("cup", "can", "jar", "pen"))],
            "classes",
        ),
    ):
        with pytest.raises(UserError, match=message):
            from_recordings(files, tmp_path / "out", progress=False)
    with pytest.raises(UserError, match="label source"):
        from_recordings([a], tmp_path / "out", sources=("guess",), progress=False)
    assert not (tmp_path / "out").exists()
