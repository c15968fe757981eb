"""Dependencies shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path
from starlette.requests import HTTPConnection

from server.backend import ConsoleBackend
from server.wire.protocol import MAX_INT


def get_console(conn: HTTPConnection) -> ConsoleBackend:
    """The backend the app was created with."""
    backend: ConsoleBackend = conn.app.state.console
    return backend


ConsoleDep = Annotated[ConsoleBackend, Depends(get_console)]

#: A database id in a URL path: a positive 64-bit integer (larger ones are 422, not 500).
DbId = Annotated[int, Path(ge=1, le=MAX_INT, description="database id")]
EventSeq = Annotated[int, Path(ge=0, le=MAX_INT, description="event number within a session")]
