from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import UserError
from models.inference.estimate import Estimate
from server.control.wrist import (
    AutonomyState,
    InputEvent,
    WristConfig,
    WristControlUnit,
)

ANGLES = {0: 0.0, 1: 45.0, 2: -60.0, 3: 90.0}


def est(target: int, p: float) -> Estimate:
    probs = [0.0] * 4
    probs[target] = 1.0
    return Estimate(
        probs=tuple(probs),
        target=target,
        target_name=f"obj{target}",
        entropy=0.0,
        mutual_info=0.0,
        data_uncertainty=0.0,
        p_calibrated=p,
        model="scripted",
    )


def unit(**kw: object) -> WristControlUnit:
    cfg = WristConfig(grasp_angles=dict(ANGLES), **kw)  # type: ignore[arg-type]
    return WristControlUnit(cfg)


def down(key: str) -> InputEvent:
    return InputEvent("keydown", key)  # type: ignore[arg-type]


def up(key: str) -> InputEvent:
    return InputEvent("keyup", key)  # type: ignore[arg-type]


def test_confident_estimate_rotates_to_grasp_angle() -> None:
    u = unit()
    cmd = u.update(est(1, 0.8), 0.0)
    assert cmd.wrist_deg == 45.0
    assert u.status.state is AutonomyState.ACTIVE


def test_threshold_is_inclusive_and_below_holds() -> None:
    u = unit()
    assert u.update(est(2, 0.49), 0.0).wrist_deg == 0.0
    assert u.status.state is AutonomyState.HOLDING
    assert u.update(est(2, 0.5), 0.1).wrist_deg == -60.0
    # dropping below θ keeps the current position
    assert u.update(est(1, 0.2), 0.2).wrist_deg == -60.0


def test_manual_mode_never_moves_even_at_p_one() -> None:
    u = unit(mode="manual")
    for i in range(10):
        assert u.update(est(3, 1.0), i * 0.1).wrist_deg == 0.0
    assert u.status.state is AutonomyState.HOLDING
    assert u.config.effective_threshold == 1.0


def test_space_toggles_gripper_and_autorepeat_is_ignored() -> None:
    u = unit()
    u.handle(down("space"), 0.0)
    u.handle(down("space"), 0.03)  # auto-repeat
    assert u.command.gripper_closed
    u.handle(up("space"), 0.1)
    u.handle(down("space"), 0.2)
    assert not u.command.gripper_closed


def test_arrow_rotates_at_rate_and_clamps() -> None:
    u = unit(manual_rate_deg_s=60.0)
    u.handle(down("right"), 0.0)
    for i in range(1, 5):
        u.handle(InputEvent("heartbeat"), i * 0.1)
    assert u.update(None, 0.5).wrist_deg == pytest.approx(30.0)
    for i in range(6, 10):
        u.handle(InputEvent("heartbeat"), i * 0.1)
    u.handle(up("right"), 1.0)
    assert u.update(None, 2.0).wrist_deg == pytest.approx(60.0)
    u.handle(down("left"), 2.0)
    u.handle(down("left"), 2.1)  # auto-repeat keydown: still one held key
    for i in range(1, 40):
        u.handle(InputEvent("heartbeat"), 2.0 + i * 0.1)
    assert u.update(None, 5.9).wrist_deg == -90.0


def test_manual_command_suspends_for_3s_after_release() -> None:
    u = unit()
    u.handle(down("left"), 0.0)
    u.handle(up("left"), 0.1)
    wrist = u.command.wrist_deg
    assert u.update(est(1, 0.99), 3.0).wrist_deg == wrist
    assert u.status.state is AutonomyState.SUSPENDED
    assert u.status.suspended_until == pytest.approx(3.1)
    assert u.update(est(1, 0.99), 3.1).wrist_deg == 45.0
    assert u.status.state is AutonomyState.ACTIVE


def test_suspension_is_configurable() -> None:
    u = unit()
    u.set_suspend_s(1.0)
    u.handle(down("right"), 0.0)
    u.handle(up("right"), 0.0)
    u.update(est(1, 0.9), 0.99)
    assert u.status.state is AutonomyState.SUSPENDED
    u.update(est(1, 0.9), 1.0)
    assert u.status.state is AutonomyState.ACTIVE


def test_stale_frame_unhealthy_bus_and_no_estimate_block() -> None:
    u = unit()
    assert u.update(est(1, 0.9), 0.0, frame_fresh=False).wrist_deg == 0.0
    assert u.status.state is AutonomyState.BLOCKED and "stale" in u.status.reason
    assert u.update(est(1, 0.9), 0.1, bus_healthy=False).wrist_deg == 0.0
    assert u.status.state is AutonomyState.BLOCKED and "bus" in u.status.reason
    u.update(None, 0.2)
    assert u.status.state is AutonomyState.BLOCKED
    assert u.update(est(1, 0.9), 0.3).wrist_deg == 45.0


def test_silent_client_stops_held_arrow_within_timeout() -> None:
    u = unit(manual_rate_deg_s=100.0, heartbeat_timeout_s=0.25)
    u.handle(down("right"), 0.0)
    u.update(None, 0.1)
    # client goes silent: no more events; the loop keeps updating
    for i in range(2, 30):
        u.update(None, i * 0.1)
    assert u.command.wrist_deg == pytest.approx(25.0)  # moved only until 0.25 s
    assert "right" not in u.held_keys
    assert u.suspended_until() == pytest.approx(0.25 + 3.0)


def test_release_all_releases_keys() -> None:
    u = unit(manual_rate_deg_s=100.0)
    u.handle(down("left"), 0.0)
    u.handle(down("space"), 0.0)
    u.handle(InputEvent("release_all"), 0.2)
    assert u.held_keys == frozenset()
    assert u.update(None, 1.0).wrist_deg == pytest.approx(-20.0)


def test_manual_rotation_starts_from_measured_position() -> None:
    u = unit(manual_rate_deg_s=100.0)
    u.update(est(3, 0.9), 0.0, arm_wrist_deg=10.0)  # commanded 90, arm still at 10
    u.update(est(3, 0.9), 0.05, arm_wrist_deg=20.0)
    u.handle(down("left"), 0.1)
    u.handle(up("left"), 0.2)
    assert u.command.wrist_deg == pytest.approx(10.0)


def test_setters_validate() -> None:
    u = unit()
    with pytest.raises(UserError):
        u.set_threshold(1.5)
    with pytest.raises(ValueError):
        u.set_suspend_s(-1)
    with pytest.raises(UserError):
        u.set_mode("auto")  # type: ignore[arg-type]
    with pytest.raises(UserError):
        WristControlUnit(WristConfig(grasp_angles={0: 120.0}))
    u.set_threshold(0.7)
    u.set_mode("manual")
    assert u.config.threshold == 0.7 and u.config.mode == "manual"


def test_input_event_validates_key() -> None:
    with pytest.raises(ValueError):
        InputEvent("keydown")
    with pytest.raises(ValueError):
        InputEvent("press", "left")  # type: ignore[arg-type]


# -- properties -------------------------------------------------------------------------------
events = st.one_of(
    st.tuples(
        st.sampled_from(["keydown", "keyup"]),
        st.sampled_from(["space", "left", "right"]),
    ),
    st.tuples(st.sampled_from(["heartbeat", "release_all", "update"]), st.none()),
)
step = st.tuples(
    st.floats(0.0, 1.5, allow_subnormal=False),  # time since previous step
    events,
    st.integers(0, 4),  # estimate target (4 = no estimate)
    st.floats(0.0, 1.0, allow_subnormal=False),  # p_calibrated
    st.booleans(),  # frame fresh
    st.booleans(),  # bus healthy
)


def run(
    steps: list[tuple[float, tuple[str, str | None], int, float, bool, bool]],
    cfg: WristConfig,
    check: object = None,
) -> WristControlUnit:
    u = WristControlUnit(cfg)
    now = 0.0
    for dt, (kind, key), target, p, fresh, healthy in steps:
        now += dt
        before = u.command.wrist_deg
        manual_event = False
        if kind != "update":
            manual_event = key in ("left", "right") or kind == "release_all"
            held_before = u.held_keys
            u.handle(InputEvent(kind, key), now)  # type: ignore[arg-type]
            manual_event = manual_event or bool(held_before & {"left", "right"})
        e = None if target == 4 else est(target, p)
        was_held = bool(u.held_keys & {"left", "right"})
        until = u.suspended_until()
        cmd = u.update(e, now, frame_fresh=fresh, bus_healthy=healthy)
        assert -90.0 <= cmd.wrist_deg <= 90.0
        if callable(check):
            check(u, now, before, cmd.wrist_deg, e, fresh, healthy, was_held, until, manual_event)
    return u


@settings(max_examples=150, deadline=None)
@given(st.lists(step, max_size=40), st.floats(0.1, 720.0, allow_subnormal=False))
def test_wrist_never_leaves_range(steps, rate) -> None:  # type: ignore[no-untyped-def]
    run(steps, WristConfig(grasp_angles=dict(ANGLES), manual_rate_deg_s=rate))


@settings(max_examples=150, deadline=None)
@given(st.lists(step, max_size=40), st.floats(0.0, 1.0, allow_subnormal=False))
def test_no_autonomous_motion_when_suspended_or_below_threshold(steps, theta) -> None:  # type: ignore[no-untyped-def]
    def check(u, now, before, after, e, fresh, healthy, was_held, until, manual_event):  # type: ignore[no-untyped-def]
        if manual_event or was_held:
            return  # manual motion is allowed
        suspended = until is not None and now < until
        below = e is None or e.p_calibrated < theta
        if suspended or below or not fresh or not healthy:
            assert after == before
        else:
            assert after == ANGLES[e.target]

    run(steps, WristConfig(grasp_angles=dict(ANGLES), threshold=theta), check)


fast_step = st.tuples(
    st.floats(0.0, 0.2, allow_subnormal=False),  # never silent longer than the heartbeat timeout
    events,
)


@settings(max_examples=150, deadline=None)
@given(st.lists(fast_step, min_size=1, max_size=40), st.floats(0.0, 10.0, allow_subnormal=False))
def test_suspension_ends_suspend_s_after_last_manual_command(steps, suspend_s) -> None:  # type: ignore[no-untyped-def]
    u = WristControlUnit(WristConfig(grasp_angles=dict(ANGLES), suspend_s=suspend_s))
    now = 0.0
    held: set[str] = set()
    last_manual: float | None = None  # oracle: when the last manual wrist command ended
    for dt, (kind, key) in [*steps, (0.1, ("release_all", None))]:
        now += dt
        if kind == "update":  # the client keeps its heartbeat going
            u.handle(InputEvent("heartbeat"), now)
            u.update(est(1, 0.9), now)
            continue
        u.handle(InputEvent(kind, key), now)  # type: ignore[arg-type]
        if kind == "keydown" and key in ("left", "right"):
            held.add(key)
        elif kind == "keyup" and key in held:
            held.discard(key)
            if not held:
                last_manual = now
        elif kind == "release_all" and held:
            held.clear()
            last_manual = now
    if last_manual is None:
        u.update(est(1, 0.9), now)
        assert u.status.state is AutonomyState.ACTIVE
        return
    t_end = last_manual + suspend_s
    if t_end - 1e-6 >= now:
        u.update(est(1, 0.9), t_end - 1e-6)
        assert u.status.state is AutonomyState.SUSPENDED
    u.update(est(1, 0.9), max(now, t_end))
    assert u.status.state is AutonomyState.ACTIVE
    assert u.command.wrist_deg == 45.0


@settings(max_examples=100, deadline=None)
@given(st.lists(step, max_size=40))
def test_manual_mode_never_moves_by_itself(steps) -> None:  # type: ignore[no-untyped-def]
    def check(u, now, before, after, e, fresh, healthy, was_held, until, manual_event):  # type: ignore[no-untyped-def]
        if not (manual_event or was_held):
            assert after == before

    run(steps, WristConfig(grasp_angles=dict(ANGLES), mode="manual"), check)


def test_emergency_stop_freezes_the_wrist_and_refuses_keys_until_rearmed() -> None:
    u = unit(suspend_s=0.0)
    u.update(est(3, 0.9), 0.0, arm_wrist_deg=0.0)  # autonomy commands 90°
    assert u.command.wrist_deg == 90.0
    u.update(est(3, 0.9), 0.1, arm_wrist_deg=20.0)  # the wrist is on its way, at 20°
    u.handle(down("right"), 0.15)
    u.handle(InputEvent("estop"), 0.2)
    assert u.estopped and u.held_keys == frozenset()
    cmd = u.update(est(3, 0.9), 0.3, arm_wrist_deg=20.5)
    assert cmd.wrist_deg == pytest.approx(20.0, abs=4.0)  # held where it was, not 90°
    frozen = cmd.wrist_deg
    assert u.status.state is AutonomyState.BLOCKED and u.status.estop
    assert "emergency stop" in u.status.reason
    closed = u.command.gripper_closed
    u.handle(down("space"), 0.4)  # refused: no gripper toggle
    u.handle(down("left"), 0.5)  # refused: no rotation
    assert u.update(est(3, 0.9), 1.5).wrist_deg == frozen
    assert u.command.gripper_closed == closed and u.held_keys == frozenset()
    u.handle(up("space"), 1.6)
    u.handle(up("left"), 1.6)
    u.handle(InputEvent("rearm"), 2.0)
    assert not u.estopped
    assert u.update(est(3, 0.9), 2.1).wrist_deg == 90.0  # autonomy acts again
    assert u.status.state is AutonomyState.ACTIVE and not u.status.estop


# --------------------------------------------------------------------------- per connection


def test_silent_connection_releases_its_arrow_although_another_sends_heartbeats() -> None:
    u = unit(manual_rate_deg_s=60.0, heartbeat_timeout_s=0.25)
    u.handle(InputEvent("keydown", "right", source="tab1"), 0.0)
    # tab1 freezes; tab2 (same user) keeps sending heartbeats.
    for i in range(1, 13):
        u.handle(InputEvent("heartbeat", source="tab2"), i * 0.1)
    cmd = u.update(None, 1.25)
    assert cmd.wrist_deg == pytest.approx(15.0)  # 0.25 s at 60 °/s, then released
    assert u.held_keys == frozenset()
    (expired,) = u.take_expired()
    assert (expired.source, expired.keys, expired.at) == ("tab1", frozenset({"right"}), 0.25)
    assert u.take_expired() == []


def test_key_held_by_two_connections_stays_held_until_both_release() -> None:
    u = unit(manual_rate_deg_s=60.0, heartbeat_timeout_s=0.25)
    u.handle(InputEvent("keydown", "right", source="a"), 0.0)
    u.handle(InputEvent("keydown", "right", source="b"), 0.05)  # not twice the rate
    u.handle(InputEvent("keyup", "right", source="a"), 0.1)
    assert u.held_keys == frozenset({"right"})
    for i in range(2, 6):
        u.handle(InputEvent("heartbeat", source="b"), i * 0.1)
    u.handle(InputEvent("keyup", "right", source="b"), 0.5)
    assert u.update(None, 0.6).wrist_deg == pytest.approx(30.0)
    assert u.take_expired() == []


def test_release_all_of_one_source_keeps_the_other_and_none_releases_every_one() -> None:
    u = unit(heartbeat_timeout_s=5.0)
    u.handle(InputEvent("keydown", "left", source="a"), 0.0)
    u.handle(InputEvent("keydown", "space", source="b"), 0.0)
    u.handle(InputEvent("release_all", source="a"), 0.1)
    assert u.held_keys == frozenset({"space"})
    u.handle(InputEvent("release_all", source=None), 0.2)
    assert u.held_keys == frozenset()
    with pytest.raises(ValueError):
        InputEvent("heartbeat", source=None)


# --------------------------------------------------------------------------- hysteresis, dwell


def fest(target: int, p: float, frame: int) -> Estimate:
    return replace(est(target, p), frame_index=frame)


def _states(u: WristControlUnit, seq: list[tuple[int, float]]) -> list[str]:
    out = []
    for i, (target, p) in enumerate(seq):
        u.update(fest(target, p, i + 1), i * 0.033)
        out.append(u.status.state.value)
    return out


HOVER = [(1, p) for p in (0.52, 0.47, 0.51, 0.48, 0.53, 0.46, 0.50, 0.49)]


def test_default_is_the_papers_rule_and_flickers_around_theta() -> None:
    states = _states(unit(), HOVER)
    assert states == ["active", "holding"] * 4


def test_hysteresis_keeps_acting_until_p_falls_below_theta_minus_h() -> None:
    u = unit(hysteresis=0.05)
    assert _states(u, HOVER) == ["active"] * 8
    u.update(fest(1, 0.44, 99), 1.0)  # below θ − h
    assert u.status.state is AutonomyState.HOLDING
    u.update(fest(1, 0.47, 100), 1.1)  # not acting any more: the full θ again
    assert u.status.state is AutonomyState.HOLDING


def test_dwell_ignores_one_confident_wrong_frame() -> None:
    u = unit(dwell_frames=3)
    seq = [(1, 0.9)] * 3 + [(2, 0.95)] + [(1, 0.9)] * 2
    assert _states(u, seq) == ["holding", "holding", "active", "holding", "active", "active"]
    assert u.command.wrist_deg == 45.0  # never went to class 2's −60°
    # The same frame seen on two ticks counts once.
    v = unit(dwell_frames=2)
    v.update(fest(3, 0.9, 7), 0.0)
    v.update(fest(3, 0.9, 7), 0.033)
    assert v.status.state is AutonomyState.HOLDING
    v.update(fest(3, 0.9, 8), 0.066)
    assert v.status.state is AutonomyState.ACTIVE and v.command.wrist_deg == 90.0


def test_hysteresis_and_dwell_are_validated() -> None:
    with pytest.raises(UserError):
        unit(hysteresis=0.6)
    with pytest.raises(UserError):
        unit(dwell_frames=0)


def test_reasons_name_the_object_not_the_class_index() -> None:
    """The recording, the audit log and replay read what the page says: the object."""
    names = {0: "bottle", 1: "mug", 2: "box"}
    u = unit(target_names=names)
    u.update(est(1, 0.8), 0.0)
    assert u.status.reason == "rotating to 45° for the mug"
    assert u.config.target_names == names
    # a class the console has no name for still says which one
    bare = unit()
    bare.update(est(3, 0.9), 0.0)
    assert bare.status.reason == "rotating to 90° for class 3"


def test_density_gate_blocks_a_confident_estimate_and_says_why() -> None:
    from server.control.wrist import DENSITY_GATE_REASON

    u = unit()
    unfamiliar = replace(est(1, 0.99), in_distribution=False, feature_distance=9.0)
    assert u.update(unfamiliar, 0.0).wrist_deg == 0.0
    assert u.status.state is AutonomyState.BLOCKED
    assert u.status.reason == DENSITY_GATE_REASON
    assert "density gate" in u.status.reason
    # the same estimate within the gate acts
    assert u.update(replace(unfamiliar, in_distribution=True), 0.1).wrist_deg == 45.0
    assert u.status.state is AutonomyState.ACTIVE
    # and a gated frame while acting keeps the wrist where it is
    assert u.update(replace(est(2, 0.99), in_distribution=False), 0.2).wrist_deg == 45.0
    assert u.status.reason == DENSITY_GATE_REASON


def test_next_expiry_is_when_the_first_silent_arrow_holder_is_released() -> None:
    u = unit(manual_rate_deg_s=60.0, heartbeat_timeout_s=0.25)
    assert u.next_expiry() is None
    u.handle(InputEvent("keydown", "space", source="a"), 0.0)
    assert u.next_expiry() is None  # the gripper key is never released by the timeout
    u.handle(InputEvent("keydown", "right", source="a"), 1.0)
    u.handle(InputEvent("keydown", "left", source="b"), 1.125)
    assert u.next_expiry() == 1.25  # a's deadline comes first
    u.handle(InputEvent("heartbeat", source="a"), 1.25)
    assert u.next_expiry() == 1.375  # now b's (1.125 + 0.25)
    # The rule: held up to the expiry itself, released by any update after it.
    u.update(None, 1.375)
    assert u.held_by("b") == frozenset({"left"})
    u.update(None, 1.376)
    assert u.held_by("b") == frozenset()
    assert u.next_expiry() == 1.5  # a (last input 1.25) still holds right
    u.handle(InputEvent("keyup", "right", source="a"), 1.4)
    assert u.next_expiry() is None


def test_expire_applies_only_the_timeout_and_says_whether_it_released() -> None:
    u = unit(manual_rate_deg_s=60.0, heartbeat_timeout_s=0.25)
    u.handle(InputEvent("keydown", "right", source="a"), 1.0)
    assert not u.expire(1.25)  # held up to the timeout itself
    assert u.expire(1.5)
    assert u.held_keys == frozenset()
    assert u.command.wrist_deg == pytest.approx(15.0)  # moved until 1.25 only
    assert not u.expire(2.0)  # nothing left to release
