"""CPU hogs for the browser benchmarks: processes that burn one core each while a run
measures what an operator would feel on a busy machine."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator

#: What each hog runs: a pure-Python busy loop (one core, no memory, no I/O).
_BURN = "while True:\n    pass\n"


@contextlib.contextmanager
def cpu_hogs(n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """Start ``n`` busy-looping processes for the duration of the ``with`` block."""
    if n < 0:
        raise ValueError(f"the number of CPU hogs must be 0 or more, got {n}")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _BURN], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        for _ in range(n)
    ]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()
