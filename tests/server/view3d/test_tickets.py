"""Tickets of the sandboxed 3-D view frame: one page and one socket each, for a while."""

from __future__ import annotations

import pytest

from server.view3d.tickets import MAX_TICKETS, ViewTickets


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_ticket_opens_one_page_and_one_socket_and_files_until_it_expires() -> None:
    clock = Clock()
    tickets = ViewTickets(ttl_s=60.0, clock=clock)
    t = tickets.issue("token-a", "session-a")
    got = tickets.admit(t, "page")
    assert got is not None and (got.session_token, got.session_id) == ("token-a", "session-a")
    assert tickets.admit(t, "page") is None  # reused
    assert tickets.admit(t, "socket") is not None
    assert tickets.admit(t, "socket") is None  # reused
    assert tickets.admit(t, "file") is not None
    assert tickets.admit(t, "file") is not None
    clock.t += 60.0
    assert tickets.admit(t, "file") is None  # expired


def test_an_expired_ticket_opens_nothing_and_is_forgotten() -> None:
    clock = Clock()
    tickets = ViewTickets(ttl_s=5.0, clock=clock)
    t = tickets.issue("token-a", "session-a")
    clock.t += 5.0
    assert tickets.admit(t, "page") is None
    assert tickets.admit(t, "socket") is None
    tickets.issue("token-a", "session-a")
    assert len(tickets) == 1  # the expired one was dropped


def test_tickets_are_unguessable_and_wrong_ones_open_nothing() -> None:
    tickets = ViewTickets()
    a, b = tickets.issue("token-a", "s"), tickets.issue("token-a", "s")
    assert a != b and len(a) >= 43  # 256 random bits, URL-safe base64
    assert tickets.admit(a[:-1] + ("A" if a[-1] != "A" else "B"), "page") is None
    assert tickets.admit("", "page") is None
    assert tickets.admit("\udcff", "page") is None  # not even valid UTF-8
    assert a not in repr(tickets._entries)  # kept only as digests


def test_the_oldest_tickets_go_first_when_full() -> None:
    tickets = ViewTickets()
    first = tickets.issue("token", "s")
    for _ in range(MAX_TICKETS):
        tickets.issue("token", "s")
    assert len(tickets) == MAX_TICKETS
    assert tickets.admit(first, "page") is None


def test_a_lifetime_must_be_positive() -> None:
    with pytest.raises(ValueError, match="positive"):
        ViewTickets(ttl_s=0)
