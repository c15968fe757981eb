"""Viser's own port, reached directly with a real WebSocket client on 127.0.0.1: refused
without the per-start secret (whatever the Origin), before viser sends anything."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import pytest
import viser
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from server.runtime.telemetry import snapshot_hub
from server.view3d.private_port import SECRET_HEADER, WS_REFUSED
from server.view3d.viser_view import ViserView

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture
def view(monkeypatch: pytest.MonkeyPatch) -> Iterator[ViserView]:
    from viser import _client_autobuild

    monkeypatch.setattr(_client_autobuild, "ensure_client_is_built", lambda: None)
    v = ViserView(snapshot_hub(), host="127.0.0.1", port=0, rate_hz=10.0)
    v.start()
    yield v
    v.stop()


async def _first(url: str, **kw: Any) -> tuple[bool, int | None]:
    """(whether a message arrived, the close code if the server closed first)."""
    async with connect(url, subprotocols=[SUBPROTOCOL], **kw) as ws:  # type: ignore[list-item]
        try:
            await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed as e:
            return False, e.rcvd.code if e.rcvd else None
        return True, None


def _ws(view: ViserView) -> str:
    assert view.url is not None and view.url.startswith("http://127.0.0.1:")
    return view.url.replace("http://", "ws://")


@pytest.mark.parametrize(
    "headers",
    [
        {},
        {"Origin": "http://evil.example"},
        {SECRET_HEADER: "guessed"},
    ],
)
def test_a_direct_client_is_refused_before_any_message(
    view: ViserView, headers: dict[str, str]
) -> None:
    assert asyncio.run(_first(_ws(view), additional_headers=headers)) == (False, WS_REFUSED)


def test_the_secret_admits_and_each_start_draws_a_new_one(view: ViserView) -> None:
    first = view.secret
    assert first and asyncio.run(_first(_ws(view), additional_headers={SECRET_HEADER: first}))[0]
    view.stop()
    view.start()
    assert view.secret and view.secret != first
    refused = asyncio.run(_first(_ws(view), additional_headers={SECRET_HEADER: first}))
    assert refused == (False, WS_REFUSED)
