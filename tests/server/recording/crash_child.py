"""Child process of the kill -9 test: records fake ticks at ~100 Hz into DIR/crash.mcap
and prints ``flushed <ticks written>`` after every flush of the file, until killed."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from server.recording.recorder import ConsoleRecording
from server.recording.writer import WriterStats
from tests.server._fakes import make_snapshot


def main() -> None:
    folder = Path(sys.argv[1])

    def flushed(stats: WriterStats) -> None:
        print(f"flushed {stats.ticks}", flush=True)

    rec = ConsoleRecording(folder, on_flush=flushed, flush_s=0.5)
    rec.start("crash.mcap")
    stop = threading.Event()
    i = 0
    while not stop.wait(0.01):
        rec.on_tick(make_snapshot(i, time.monotonic()))
        i += 1


if __name__ == "__main__":
    main()
