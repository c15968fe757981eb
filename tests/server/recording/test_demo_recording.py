"""A scripted demo run on the simulated arm with the shipped recognizer, recorded during
a study session, read back with the ``mcap`` reader: every channel, its schema and its
message count."""

from __future__ import annotations

import json
import threading
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from server.recording.channels import CHANNELS
from server.recording.reader import messages, summary
from server.recording.setup import build_recording
from server.runtime.assembly import build_console
from server.runtime.telemetry import Snapshot
from server.settings import load_config
from server.study.schemas import ParticipantCreate
from server.study.service import StudyService
from server.wire.protocol import KeyDown, KeyUp, ScriptedRun, SettingsUpdate
from tests.server.auth.helpers import make_auth

REPO = Path(__file__).resolve().parents[3]


@pytest.mark.slow
def test_scripted_demo_run_is_recorded_on_every_channel(tmp_path: Path) -> None:
    import asyncio

    cfg = load_config(
        None,
        {
            "viser": False,
            "port": 0,
            "recordings_dir": tmp_path / "rec",
            "checkpoints": REPO / "models" / "checkpoints",
        },
    )
    console = build_console(cfg)
    auth = make_auth(tmp_path / "db")
    study = StudyService(auth.db)
    rec = build_recording(console, cfg, study=study, auth=auth)
    reaches: list[bool] = []
    done = threading.Event()

    def watch(snap: Snapshot) -> None:
        reaches.append(snap.reach.active)
        if any(reaches) and not snap.reach.active:
            done.set()

    console.tick_listeners.append(watch)
    try:
        console.start()
        p = study.create_participant(ParticipantCreate(code="P01", seed=1))
        sid = study.start_next(p.id).id
        auth.lease.request("op", "operator")
        console.control(KeyDown(type="keydown", key="left"), source="conn-1")
        console.control(KeyUp(type="keyup", key="left"), source="conn-1")
        asyncio.run(console.update_settings(SettingsUpdate(threshold=0.6)))
        console.control(ScriptedRun(type="scripted_run", targets=[1]), source="conn-1")
        assert done.wait(60), "the reach did not end"
        study.mark(sid)
        study.counting_error(sid, "said 71")
        study.stop(sid)
        study.flush()
        detail = study.session(sid)
    finally:
        rec.close()
        console.stop()
        study.close()
        auth.close()
    assert len(detail.recordings) == 1
    path = tmp_path / "rec" / detail.recordings[0]
    stats = next(s for s in rec.finished if s.path == path)
    assert stats.dropped == 0 and stats.error is None

    # The file is complete and the registry's reader opens it.
    with open(path, "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None
        schema_of = {c.topic: s.schemas[c.schema_id].name for c in s.channels.values()}
        counts: Counter[str] = Counter()
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] += 1
    expected = {c.topic: c.schema for c in CHANNELS}
    for topic, schema in schema_of.items():
        assert expected[topic] == schema
    assert set(schema_of) == set(expected)  # every channel has messages
    assert counts == Counter(stats.messages)  # everything written is in the file
    # Every tick of the reach lies inside the session, so all of them are in the file
    # (how many there are depends on how fast this machine ran the loop, not a count).
    reach_ticks = sum(reaches)
    assert counts["/arm"] == counts["/loop"] == stats.ticks >= reach_ticks > 0
    assert counts["/tf"] > 0 and counts["/scene"] >= 1
    assert stats.ticks >= counts["/camera"] >= counts["/estimate"] > 0
    assert counts["/input"] == 3  # keydown, keyup, scripted_run (heartbeats are not kept)
    assert counts["/settings"] == 2  # at the start, θ 0.6
    by_topic: dict[str, list[object]] = {}
    for m in messages(path):
        by_topic.setdefault(m.topic, []).append(m.decoded)
    study_kinds = [e["kind"] for e in by_topic["/study"]]  # type: ignore[index]
    assert study_kinds[0] == "start" and study_kinds[-3:] == ["mark", "counting_error", "stop"]
    assert by_topic["/input"][0] == {
        "type": "keydown",
        "key": "left",
        "source": "conn-1",
        "message": {"type": "keydown", "key": "left"},
    }
    assert by_topic["/settings"][-1]["threshold"] == 0.6  # type: ignore[index]
    assert by_topic["/lease"][0]["holder"] == "op"  # type: ignore[index]
    assert any(r["active"] and r["target"] == 1 for r in by_topic["/reach"])  # type: ignore[index]
    cam = by_topic["/camera"][0]
    assert cam.format == "jpeg" and bytes(cam.data[:2]) == b"\xff\xd8"  # type: ignore[attr-defined]
    est = by_topic["/estimate"][0]
    assert est["model"] == "bmlp" and len(est["probs"]) == 4  # type: ignore[index]
    info = summary(path)
    meta = info["metadata"]["grasp"]
    assert meta["kind"] == "study_session" and meta["session_id"] == str(sid)
    assert json.loads(meta["class_names"])[:2] == ["bottle", "box"]
