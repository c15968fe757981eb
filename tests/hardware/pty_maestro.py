"""A fake Maestro on the other end of a pseudo-terminal.

A thread reads the bytes the driver writes to the pty, parses the compact protocol and
answers Get Position / Get Errors like the controller does. The driver talks to a real
tty through pyserial; nothing in pyserial is mocked.

``port`` is a symlink to the pty's slave side, so a test can unplug (close the pty and
remove the link) and plug back (new pty, same path) like a USB device coming back.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import tty
from pathlib import Path

#: The answer timeout for a driver talking to this peer. The peer is a thread of the test
#: process, which a busy machine may not run for a while; the driver's 0.1 s default is
#: for a real controller, which answers within milliseconds whatever the host does. Tests
#: of the timeout itself set their own.
PEER_ANSWER_S = 2.0


class PtyMaestro:
    def __init__(self, link: Path) -> None:
        self.port = str(link)
        self._link = link
        self.received = bytearray()  # every byte the driver wrote, across plug cycles
        self.commands: list[tuple[int, ...]] = []  # parsed packets
        self.targets: dict[int, int] = {}  # quarter-µs
        self.speeds: dict[int, int] = {}
        self.accels: dict[int, int] = {}
        self.error_bits = 0
        self.answer = True  # False: swallow queries (a hung controller)
        self._cond = threading.Condition()
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._buf = bytearray()
        self.plug()

    # -- plug cycle ------------------------------------------------------------------
    def plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        self._master, self._slave = master, slave
        with contextlib.suppress(FileNotFoundError):
            self._link.unlink()
        self._link.symlink_to(os.ttyname(slave))
        self._stop = threading.Event()
        self._buf = bytearray()
        self._thread = threading.Thread(target=self._serve, name="pty-maestro", daemon=True)
        self._thread.start()

    def unplug(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with contextlib.suppress(FileNotFoundError):
            self._link.unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    close = unplug

    # -- protocol ----------------------------------------------------------------------
    def _serve(self) -> None:
        master = self._master
        assert master is not None
        stop = self._stop
        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.02)
            if not r:
                continue
            try:
                data = os.read(master, 256)
            except OSError:
                return
            if not data:
                continue
            with self._cond:
                self.received.extend(data)
                self._buf.extend(data)
                self._parse(master)
                self._cond.notify_all()

    def _parse(self, master: int) -> None:
        sizes = {0x84: 4, 0x87: 4, 0x89: 4, 0x90: 2, 0xA1: 1, 0xA2: 1}
        buf = self._buf
        while buf:
            cmd = buf[0]
            if cmd not in sizes:
                self.error_bits |= 1 << 4  # serial protocol error
                del buf[0]
                continue
            n = sizes[cmd]
            if len(buf) < n:
                return
            pkt = tuple(buf[:n])
            del buf[:n]
            if any(b & 0x80 for b in pkt[1:]):
                self.error_bits |= 1 << 4
                continue
            self.commands.append(pkt)
            if cmd in (0x84, 0x87, 0x89):
                value = pkt[2] | (pkt[3] << 7)
                {0x84: self.targets, 0x87: self.speeds, 0x89: self.accels}[cmd][pkt[1]] = value
            elif cmd == 0xA2:
                self.targets = {ch: 6000 for ch in self.targets}
            elif cmd == 0x90 and self.answer:
                pos = self.targets.get(pkt[1], 0)
                os.write(master, bytes((pos & 0xFF, pos >> 8)))
            elif cmd == 0xA1 and self.answer:
                bits, self.error_bits = self.error_bits, 0
                os.write(master, bytes((bits & 0xFF, bits >> 8)))

    def wait_commands(self, n: int, timeout: float = 5.0) -> list[tuple[int, ...]]:
        """Block until at least ``n`` packets have been parsed; return them all."""
        with self._cond:
            ok = self._cond.wait_for(lambda: len(self.commands) >= n, timeout=timeout)
        if not ok:
            raise TimeoutError(f"expected {n} packets, got {len(self.commands)}")
        return list(self.commands)
