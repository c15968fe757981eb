import pytest

from server.auth.lease import ControlLease, LeaseError, LeaseState


def test_request_release_and_handover_flow() -> None:
    changes: list[tuple[str, str, LeaseState]] = []
    lease = ControlLease(on_change=lambda a, by, s: changes.append((a, by, s)))
    assert lease.request("op", "operator").holder == "op"
    s = lease.request("op2", "operator")
    assert s.holder == "op" and s.pending == "op2"
    with pytest.raises(LeaseError) as e:
        lease.handover("op2", "operator", "op2", "operator")  # not the holder
    assert e.value.status == 403
    s = lease.handover("op", "operator", None, "operator")  # to the pending requester
    assert s.holder == "op2" and s.pending is None
    assert lease.holds("op2") and not lease.holds("op")
    s = lease.release("op2", "operator")
    assert s.holder is None
    assert [a for a, _, _ in changes] == [
        "lease.grant",
        "lease.request",
        "lease.handover",
        "lease.release",
    ]


def test_release_goes_to_the_pending_requester() -> None:
    lease = ControlLease()
    lease.request("op", "operator")
    lease.request("clin", "clinician")
    assert lease.release("op", "operator").holder == "clin"


def test_observers_never_hold_it_and_admin_can_take_over() -> None:
    lease = ControlLease()
    with pytest.raises(LeaseError):
        lease.request("obs", "observer")
    assert not lease.acquire_if_free("obs", "observer")
    assert lease.acquire_if_free("op", "operator")
    assert not lease.acquire_if_free("op2", "operator")
    with pytest.raises(LeaseError):
        lease.handover("admin", "admin", "obs", "observer")
    with pytest.raises(LeaseError):
        lease.handover("admin", "admin", "ghost", None)
    assert lease.handover("admin", "admin", "op2", "operator").holder == "op2"
    with pytest.raises(LeaseError):
        lease.release("op", "operator")  # no longer the holder
    assert lease.release("admin", "admin").holder is None


def test_disabled_user_loses_lease() -> None:
    lease = ControlLease()
    lease.request("op", "operator")
    lease.drop_user("op")
    assert lease.state.holder is None


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _absent_lease(clock: _Clock, changes: list[tuple[str, str, LeaseState]]) -> ControlLease:
    return ControlLease(
        on_change=lambda a, by, s: changes.append((a, by, s)), clock=clock, absent_release_s=30.0
    )


def test_a_holder_without_a_control_connection_loses_the_lease() -> None:
    clock, changes = _Clock(), []
    lease = _absent_lease(clock, changes)
    lease.request("op", "operator")  # by REST: no control connection at all
    clock.t += 29.9
    assert lease.state.holder == "op"
    clock.t += 0.1
    s = lease.state
    assert s.holder is None and s.since is None
    assert s.note == "op's control lease was released: no control connection for 30 s"
    assert changes[-1][:2] == ("lease.expire", "op")
    assert lease.release_absent() is None  # once
    assert lease.request("clin", "clinician").note is None  # the next change clears it


def test_the_clock_runs_from_the_last_connection_closing() -> None:
    clock, changes = _Clock(), []
    lease = _absent_lease(clock, changes)
    lease.connected("op")
    assert lease.acquire_if_free("op", "operator")
    lease.connected("op")  # a second tab
    clock.t += 3600.0  # connected all along
    assert lease.release_absent() is None
    lease.disconnected("op")
    clock.t += 60.0  # one tab still open
    assert lease.release_absent() is None
    lease.disconnected("op")
    clock.t += 29.0
    assert lease.release_absent() is None
    lease.connected("op")  # back in time: the clock stops
    clock.t += 60.0
    assert lease.state.holder == "op"
    lease.disconnected("op")
    clock.t += 30.0
    released = lease.release_absent()
    assert released is not None and released.holder is None
    assert [a for a, _, _ in changes] == ["lease.grant", "lease.expire"]


def test_a_pending_requester_gets_the_lease_of_a_holder_who_left() -> None:
    clock, changes = _Clock(), []
    lease = _absent_lease(clock, changes)
    lease.connected("op")
    lease.acquire_if_free("op", "operator")
    lease.connected("clin")
    lease.request("clin", "clinician")
    lease.disconnected("op")
    clock.t += 30.0
    s = lease.state
    assert s.holder == "clin" and s.pending is None and s.since == clock.t
    assert s.note is not None and s.note.endswith("; clin has it now")
    clock.t += 3600.0  # clin is connected: keeps it
    assert lease.state.holder == "clin"


def test_no_absent_release_when_switched_off() -> None:
    clock = _Clock()
    for off in (None, 0.0):
        lease = ControlLease(clock=clock, absent_release_s=off)
        lease.request("op", "operator")
        clock.t += 1e6
        assert lease.state.holder == "op"


def test_the_note_stays_for_whoever_opens_a_control_connection_then_expires() -> None:
    from server.auth.lease import NOTE_S

    clock, changes = _Clock(), []
    lease = _absent_lease(clock, changes)
    lease.request("op", "operator")
    clock.t += 30.0
    lease.connected("clin")  # clin opens the console: takes the free lease
    assert lease.acquire_if_free("clin", "clinician")
    s = lease.state
    assert s.holder == "clin" and s.note is not None and s.note.startswith("op's control")
    clock.t += NOTE_S
    assert lease.state.note is None and lease.state.holder == "clin"
