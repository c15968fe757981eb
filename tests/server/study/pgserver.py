"""A private PostgreSQL server for the tests: Debian's ``postgresql`` binaries, a fresh
cluster in a temporary folder, listening on 127.0.0.1 at a free port and on a socket in
that folder. No system service is used or touched.

PostgreSQL refuses to run as root; when the tests run as root the cluster belongs to the
``postgres`` account (created by Debian's package) or, failing that, ``nobody``.
"""

from __future__ import annotations

import contextlib
import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path
from typing import Any

#: The superuser of the test cluster (trust authentication: no password).
SUPERUSER = "grasp"


def find_bindir() -> Path | None:
    """The folder with ``initdb``, ``pg_ctl`` and ``postgres``: on PATH, else the
    newest ``/usr/lib/postgresql/N/bin`` (where Debian puts them)."""
    on_path = shutil.which("pg_ctl")
    if on_path and shutil.which("initdb"):
        d = Path(on_path).resolve().parent
        if (d / "postgres").exists() and (d / "initdb").exists():
            return d
    found = []
    for d in glob.glob("/usr/lib/postgresql/*/bin"):
        with contextlib.suppress(ValueError):
            found.append((int(Path(d).parent.name), Path(d)))
    for _, d in sorted(found, reverse=True):
        if all((d / x).exists() for x in ("initdb", "pg_ctl", "postgres")):
            return d
    return None


def skip_reason() -> str | None:
    """Why PostgreSQL tests cannot run here (None: they can)."""
    if find_bindir() is None:
        return "PostgreSQL server binaries not found (Debian package `postgresql`; `make setup`)"
    try:
        import psycopg  # noqa: F401
    except ImportError:
        return "psycopg is not installed (pip install -e '.[dev]')"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _base_dir() -> str:
    """Where the cluster's folder goes: the temp folder, unless the server account could
    not reach it (as root) or its socket path would be too long (107 bytes)."""
    base = Path(tempfile.gettempdir()).resolve()
    reachable = all(p.stat().st_mode & 0o001 for p in (base, *base.parents))
    if (os.geteuid() == 0 and not reachable) or len(str(base)) > 60:
        return "/tmp"
    return str(base)


class PgServer:
    """One running test cluster; :meth:`database` makes a fresh, empty database."""

    def __init__(self, bindir: Path) -> None:
        self.bindir = bindir
        self.root = Path(tempfile.mkdtemp(prefix="grasp-pg-", dir=_base_dir()))
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self.port = 0
        self._as: dict[str, Any] = {}
        if os.geteuid() == 0:
            try:
                pw = pwd.getpwnam("postgres")
            except KeyError:
                pw = pwd.getpwnam("nobody")
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
            self._as = {"user": pw.pw_uid, "group": pw.pw_gid, "extra_groups": []}
        self._count = 0

    def _run(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(self.bindir / args[0]), *args[1:]],
            cwd=self.root,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
            **self._as,
        )

    def _check(self, r: subprocess.CompletedProcess[str], what: str) -> None:
        if r.returncode != 0:
            tail = self.log.read_text()[-2000:] if self.log.exists() else ""
            raise RuntimeError(f"{what} failed ({r.returncode}): {r.stderr}\n{tail}")

    def init(self) -> None:
        r = self._run(
            "initdb",
            "-D",
            str(self.data),
            "-U",
            SUPERUSER,
            "--auth=trust",
            "-E",
            "UTF8",
            "--locale=C.UTF-8",
            "--no-sync",
        )
        self._check(r, "initdb")

    def start(self) -> None:
        """Start (or restart) the server; a fresh port is tried if the last is taken."""
        for attempt in range(5):
            if not self.port or attempt:
                self.port = _free_port()
            opts = (
                f"-c listen_addresses=127.0.0.1 -c port={self.port} "
                f"-c unix_socket_directories={self.root} -c max_connections=60"
            )
            r = self._run(
                "pg_ctl", "-D", str(self.data), "-l", str(self.log), "-w", "-o", opts, "start"
            )
            if r.returncode == 0:
                return
            if "could not bind" not in self.log.read_text():
                break
        self._check(r, "pg_ctl start")

    def stop(self, mode: str = "fast") -> None:
        self._run("pg_ctl", "-D", str(self.data), "-m", mode, "-w", "stop")

    def url(self, dbname: str) -> str:
        return f"postgresql+psycopg://{SUPERUSER}@127.0.0.1:{self.port}/{dbname}"

    def admin(self) -> Any:
        import psycopg

        return psycopg.connect(
            host="127.0.0.1", port=self.port, user=SUPERUSER, dbname="postgres", autocommit=True
        )

    def database(self) -> str:
        """A new empty database; returns its SQLAlchemy URL."""
        self._count += 1
        name = f"t{self._count}"
        with self.admin() as c:
            c.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def drop(self, url: str) -> None:
        name = url.rsplit("/", 1)[1]
        with self.admin() as c:
            c.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")

    def close(self) -> None:
        self.stop("immediate")
        shutil.rmtree(self.root, ignore_errors=True)
