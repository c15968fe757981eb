from collections.abc import Iterator
from pathlib import Path

import pytest

from hardware.base import DeviceError, ServoCommand
from hardware.config import ChannelConfig, MaestroConfig
from hardware.maestro import (
    Maestro,
    MaestroBus,
    decode_errors,
    encode_14bit,
    get_errors_bytes,
    get_position_bytes,
    go_home_bytes,
    set_acceleration_bytes,
    set_speed_bytes,
    set_target_bytes,
)
from tests.hardware.pty_maestro import PEER_ANSWER_S, PtyMaestro


@pytest.fixture
def peer(tmp_path: Path) -> Iterator[PtyMaestro]:
    p = PtyMaestro(tmp_path / "ttyMaestro")
    yield p
    p.unplug()


# -- byte-exact examples from the Maestro user's guide -------------------------------------
def test_set_target_channel2_1500us_matches_guide() -> None:
    assert set_target_bytes(2, 1500 * 4) == bytes([0x84, 0x02, 0x70, 0x2E])


def test_set_target_channel0_1500us_matches_guide() -> None:
    assert set_target_bytes(0, 6000) == bytes([132, 0, 112, 46])


def test_set_speed_matches_guide() -> None:
    # "0x87, 0x05, 0x0C, 0x01 sets the speed of servo channel 5 to a value of 140"
    assert set_speed_bytes(5, 140) == bytes([0x87, 0x05, 0x0C, 0x01])


def test_set_acceleration_matches_guide() -> None:
    # "0x89, 0x05, 0x04, 0x00 sets the acceleration of servo channel 5 to a value of 4"
    assert set_acceleration_bytes(5, 4) == bytes([0x89, 0x05, 0x04, 0x00])


def test_query_and_home_bytes() -> None:
    assert get_position_bytes(3) == b"\x90\x03"
    assert get_errors_bytes() == b"\xa1"
    assert go_home_bytes() == b"\xa2"


def test_encode_14bit_rejects_overflow() -> None:
    assert encode_14bit(0x3FFF) == b"\x7f\x7f"
    with pytest.raises(ValueError):
        encode_14bit(0x4000)


def test_decode_errors_names_bits() -> None:
    assert decode_errors(0) == ()
    assert decode_errors(0b1) == ("serial_signal_error",)
    assert decode_errors((1 << 2) | (1 << 4) | (1 << 8)) == (
        "serial_rx_buffer_full",
        "serial_protocol_error",
        "script_program_counter_error",
    )


# -- driver against the pty peer -------------------------------------------------------------
def test_driver_sends_exact_bytes_over_the_tty(peer: PtyMaestro) -> None:
    with Maestro(peer.port, timeout_s=PEER_ANSWER_S, channels={2: ChannelConfig(channel=2)}) as m:
        assert m.set_target_us(2, 1500) == 1500.0
        peer.wait_commands(1)
    assert bytes(peer.received) == bytes([0x84, 0x02, 0x70, 0x2E])


def test_driver_clamps_and_returns_what_it_sent(peer: PtyMaestro) -> None:
    ch = ChannelConfig(channel=1, min_us=1100, max_us=1900)
    with Maestro(peer.port, timeout_s=PEER_ANSWER_S, channels={1: ch}) as m:
        assert m.set_target_us(1, 2500) == 1900.0
        assert m.set_target_us(1, 10) == 1100.0
        assert m.set_target_us(1, 1234.3) == 1234.25  # quarter-µs resolution
        assert m.get_position_us(1) == 1234.25
    assert peer.targets[1] == 4937


def test_degrees_mapping_direction_and_clamp(peer: PtyMaestro) -> None:
    ch = ChannelConfig(channel=0, direction=-1, neutral_us=1500, us_per_deg=5.0)
    with Maestro(peer.port, timeout_s=PEER_ANSWER_S, channels={0: ch}) as m:
        assert m.set_target_deg(0, 30) == pytest.approx(30)
        assert m.get_position_us(0) == 1350.0
        assert m.set_target_deg(0, -150) == pytest.approx(-100)  # max 2000 µs
        assert m.get_position_us(0) == 2000.0


def test_get_errors_reads_and_clears(peer: PtyMaestro) -> None:
    peer.error_bits = (1 << 1) | (1 << 5)
    with Maestro(peer.port, timeout_s=PEER_ANSWER_S) as m:
        assert m.get_errors() == ("serial_overrun_error", "serial_timeout_error")
        assert m.get_errors() == ()


def test_speed_acceleration_and_home(peer: PtyMaestro) -> None:
    with Maestro(peer.port, timeout_s=PEER_ANSWER_S) as m:
        m.set_speed(3, 140)
        m.set_acceleration(3, 300)  # clamped to 255
        m.set_target_us(3, 1800)
        m.go_home()
        assert m.get_position_us(3) == 1500.0
    assert peer.speeds[3] == 140 and peer.accels[3] == 255


def test_a_write_survives_a_process_stall(
    peer: PtyMaestro, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A busy machine stops the process for a moment: pyserial's clock then jumps between
    the start of a write and its check, although the bytes went out. A stall of 0.5 s is
    not a device fault (with the read timeout of 0.1 s as write timeout it was)."""
    import serial.serialutil

    real = serial.serialutil.Timeout.TIME
    stall = [0.0]

    def clock() -> float:
        stall[0] += 0.25  # every reading of the clock is 0.25 s after the one before
        return real() + stall[0]

    with Maestro(peer.port, timeout_s=PEER_ANSWER_S) as m:
        monkeypatch.setattr(serial.serialutil.Timeout, "TIME", staticmethod(clock))
        assert m.set_target_us(2, 1600) == 1600.0
        monkeypatch.setattr(serial.serialutil.Timeout, "TIME", staticmethod(real))
    assert peer.wait_commands(1)[-1][:2] == (0x84, 2)


def test_missing_port_is_a_clear_device_error(tmp_path: Path) -> None:
    with pytest.raises(DeviceError, match="not found"):
        Maestro(str(tmp_path / "nothing")).connect()


def test_silent_controller_times_out(peer: PtyMaestro) -> None:
    peer.answer = False
    m = Maestro(peer.port, timeout_s=0.05)
    m.connect()
    with pytest.raises(DeviceError, match="no answer"):
        m.get_position_us(0)
    assert not m.is_open


def test_bus_maps_command_to_channels_and_reports_errors(peer: PtyMaestro) -> None:
    cfg = MaestroConfig(
        port=peer.port,
        timeout_s=PEER_ANSWER_S,
        wrist=ChannelConfig(channel=4, speed=60),
        gripper=ChannelConfig(channel=5),
        gripper_open_us=1200,
        gripper_closed_us=1800,
    )
    with MaestroBus(cfg) as bus:
        st = bus.apply(ServoCommand(wrist_deg=45.0, gripper_closed=True))
        assert st.healthy and st.errors == ()
        assert st.wrist_cmd_deg == pytest.approx(45.0, abs=0.05)
        assert st.wrist_deg == pytest.approx(45.0, abs=0.05)
        assert peer.targets[4] == round((1500 + 45 * 500 / 90) * 4)
        assert peer.targets[5] == 1800 * 4
        st = bus.apply(ServoCommand(wrist_deg=200.0, gripper_closed=False))
        assert st.wrist_cmd_deg == pytest.approx(90.0)  # clamped to max_us 2000
        assert peer.targets[5] == 1200 * 4
        peer.error_bits = 1 << 3
        st = bus.state()
        assert not st.healthy and st.errors == ("serial_crc_error",)
    assert peer.speeds[4] == 60


def test_bus_reports_a_serial_timeout_the_device_raised(
    peer: PtyMaestro, caplog: pytest.LogCaptureFixture
) -> None:
    """The Maestro's serial timeout fired while the host was silent (a dead control loop):
    the state after it says so, also when it was latched before connect() (a restarted
    loop finds it there), and once only: reading the register clears it."""
    peer.error_bits = 1 << 5  # raised while nobody was connected
    with MaestroBus(MaestroConfig(port=peer.port, timeout_s=PEER_ANSWER_S)) as bus:
        st = bus.apply(ServoCommand(wrist_deg=0.0, gripper_closed=False))
        assert not st.healthy and st.errors == ("serial_timeout_error",)
        assert "sent the servos to their home positions" in caplog.text
        assert bus.apply(ServoCommand(wrist_deg=0.0, gripper_closed=False)).healthy
        peer.error_bits = 1 << 5  # raised while connected
        caplog.clear()
        st = bus.state()
        assert not st.healthy and st.errors == ("serial_timeout_error",)
        assert "home positions" in caplog.text


def test_bus_unplug_raises_then_reconnects(peer: PtyMaestro) -> None:
    bus = MaestroBus(MaestroConfig(port=peer.port, timeout_s=PEER_ANSWER_S))
    bus.connect()
    bus.apply(ServoCommand(0.0, False))
    peer.unplug()
    with pytest.raises(DeviceError):
        bus.apply(ServoCommand(10.0, False))
        bus.apply(ServoCommand(10.0, False))
    assert not bus.connected
    with pytest.raises(DeviceError, match="not found"):
        bus.connect()
    peer.plug()
    bus.connect()
    assert bus.apply(ServoCommand(10.0, True)).healthy
    bus.close()
