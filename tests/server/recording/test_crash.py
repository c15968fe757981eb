"""kill -9 while recording: the file left behind opens and holds every message up to
the last flush (at most ``FLUSH_S`` before the kill); ``repair`` gives it a summary."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from server.recording.reader import is_complete, messages, repair, summary
from server.recording.writer import FLUSH_S

REPO = Path(__file__).resolve().parents[3]


def test_kill_9_loses_at_most_the_last_flush_interval(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.server.recording.crash_child", str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )
    assert proc.stdout is not None
    flushed = 0
    try:
        for _ in range(3):
            line = proc.stdout.readline()
            assert line.startswith("flushed "), line
            flushed = int(line.split()[1])
        killed_at = time.time()
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    path = tmp_path / "crash.mcap"
    assert not is_complete(path)  # no summary: the writer never closed it

    ticks = [m.decoded["tick"] for m in messages(path, topics={"/arm"})]
    assert ticks == list(range(len(ticks)))  # nothing missing before the end
    assert len(ticks) >= flushed > 0  # everything flushed before the kill is there
    last_ns = max(m.log_time for m in messages(path))
    assert killed_at - last_ns / 1e9 <= 2 * FLUSH_S  # at most the last second lost

    out, kept = repair(path)
    assert out == path and kept == summary(path)["messages"]
    assert (tmp_path / "crash.mcap.broken").exists()
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        arm = [m for _, c, m in reader.iter_messages() if c.topic == "/arm"]
    assert len(arm) == len(ticks)


@pytest.mark.slow
def test_kill_9_of_the_server_leaves_a_readable_recording(tmp_path: Path) -> None:
    """``grasp serve --record`` (simulated arm, loop in its own process), both processes
    killed with SIGKILL after the recording's third flush (read from its debug log)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl", "GRASP_LOG_LEVEL": "10"}
    cmd = [
        sys.executable,
        "-m",
        "grasp",
        "serve",
        "--record",
        str(tmp_path / "rec"),
        "--port",
        "0",
        "--no-viser",
        "--database",
        f"sqlite:///{tmp_path / 'console.db'}",
    ]
    proc = subprocess.Popen(
        cmd,
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=REPO,
        start_new_session=True,
    )
    assert proc.stderr is not None
    flushed = 0
    seen = 0
    try:
        for line in proc.stderr:
            if "flushed:" in line and "server.recording.writer" in line:
                flushed = int(line.split("flushed:")[1].split()[0])
                seen += 1
                if seen == 3:
                    break
        assert seen == 3, "the server never flushed its recording"
        killed_at = time.time()
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    (path,) = (tmp_path / "rec").glob("run-*.mcap")
    assert not is_complete(path)
    ticks = [m.decoded["tick"] for m in messages(path, topics={"/arm"})]
    assert len(ticks) >= flushed > 0
    assert ticks == sorted(ticks)
    assert killed_at - max(m.log_time for m in messages(path)) / 1e9 <= 2 * FLUSH_S
    assert repair(path)[1] == summary(path)["messages"]
