"""CPU time of a bench's own processes, read from ``/proc`` (Linux), by group.

A browser benchmark on a machine without GPU rendering is a contest for the CPU
between the control loop, the web process and the browser (whose GPU process draws
the 3-D view in software). ``CpuMeter`` says who took how much over an interval, in
cores (CPU seconds per wall second), so two settings can be compared by what they
cost, not only by the latencies that the contest produces.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

PROC = Path("/proc")


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, user + system CPU seconds) of ``pid``; None once it is gone."""
    try:
        raw = (PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    # The command name (field 2) is in parentheses and may hold spaces.
    fields = raw[raw.rindex(")") + 2 :].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / ticks


def _comm(pid: int) -> str:
    try:
        return (PROC / str(pid) / "comm").read_text().strip()
    except OSError:
        return ""


def descendants(root: int) -> list[int]:
    """Every living process below ``root`` (children, their children, …)."""
    parent: dict[int, int] = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None:
                parent[int(entry.name)] = st[0]
    out: list[int] = []
    frontier = {root}
    while frontier:
        kids = {pid for pid, pp in parent.items() if pp in frontier and pid not in out}
        out.extend(sorted(kids))
        frontier = kids
    return out


def _cpu_by_group(groups: dict[str, Callable[[], list[int]]]) -> dict[int, tuple[str, float]]:
    out: dict[int, tuple[str, float]] = {}
    for name, pids in groups.items():
        for pid in pids():
            st = _stat(pid)
            if st is not None and pid not in out:
                out[pid] = (name, st[1])
    return out


class CpuMeter:
    """``start()`` … ``stop()``: the cores each group of processes used in between.

    ``groups`` maps a name to a function that lists the group's pids when called (at
    both ends: a process that started in between counts from zero, one that ended in
    between is left out, so a short-lived process is under-counted)."""

    def __init__(self, groups: dict[str, Callable[[], list[int]]]) -> None:
        self.groups = groups
        self._t0: float | None = None
        self._before: dict[int, tuple[str, float]] = {}

    def start(self) -> None:
        self._before = _cpu_by_group(self.groups)
        self._t0 = time.monotonic()

    def stop(self) -> dict[str, float]:
        """Cores (CPU seconds per second) per group since ``start()``."""
        if self._t0 is None:
            raise RuntimeError("CpuMeter.stop() without start()")
        wall = time.monotonic() - self._t0
        after = _cpu_by_group(self.groups)
        used = dict.fromkeys(self.groups, 0.0)
        for pid, (name, cpu) in after.items():
            before = self._before.get(pid)
            used[name] += cpu - (before[1] if before is not None and before[0] == name else 0.0)
        self._t0 = None
        if wall <= 0:
            return used
        return {name: round(max(0.0, s) / wall, 3) for name, s in used.items()}


def browser_pids(root: int | None = None) -> list[int]:
    """The Chromium processes started below ``root`` (default: this process)."""
    return [p for p in descendants(os.getpid() if root is None else root) if "chrom" in _comm(p)]


def chromium_kind(pid: int) -> str:
    """A Chromium process's ``--type`` (``gpu-process``, ``renderer``, …); ``browser``
    for the main process, which has none."""
    try:
        raw = (PROC / str(pid) / "cmdline").read_bytes()
    except OSError:
        return "gone"
    # Chromium rewrites its command line as one space-separated title: split on both.
    for a in raw.replace(b"\0", b" ").split():
        if a.startswith(b"--type="):
            return a[len(b"--type=") :].decode(errors="replace")
    return "browser"


def browser_groups(root: int | None = None) -> dict[str, Callable[[], list[int]]]:
    """The browser's processes in three groups: ``gpu`` (which draws and composites,
    in software without a GPU), ``renderers`` (pages and out-of-process frames, their
    scripts and layout) and ``browser other`` (main process, network, utilities)."""

    def kind_is(pred: Callable[[str], bool]) -> Callable[[], list[int]]:
        return lambda: [p for p in browser_pids(root) if pred(chromium_kind(p))]

    return {
        "gpu": kind_is(lambda k: k == "gpu-process"),
        "renderers": kind_is(lambda k: k == "renderer"),
        "browser other": kind_is(lambda k: k not in ("gpu-process", "renderer")),
    }
