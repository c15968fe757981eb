"""Pololu Maestro USB servo controller over pyserial, compact protocol.

Byte layouts (Maestro user's guide, "Serial Servo Commands"):

=================  ==========================================  =====================
command            bytes sent                                   answer
=================  ==========================================  =====================
Set Target         0x84, channel, target & 0x7F, target >> 7     —
Set Speed          0x87, channel, speed & 0x7F, speed >> 7       —
Set Acceleration   0x89, channel, accel & 0x7F, accel >> 7       —
Get Position       0x90, channel                                 low byte, high byte
Get Errors         0xA1                                          low byte, high byte
Go Home            0xA2                                          —
=================  ==========================================  =====================

Targets and positions are in quarter-microseconds: channel 2 to 1500 µs is
``0x84 0x02 0x70 0x2E`` (1500 × 4 = 6000). Reading the errors clears them.

The serial timeout (a device setting, off by default; docs/hardware.md says how to set
it for the wrist): when the Maestro hears no valid command for that long it raises
``serial_timeout_error`` (bit 5) and, as on every error, sends its servos to their home
positions. That is what protects the arm when the host goes silent (a crashed control
loop). :class:`MaestroBus` reports it in the state after it happened, also when it was
latched before ``connect()`` (a restarted loop finds it there).
"""

from __future__ import annotations

import errno
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import serial

from hardware.base import ArmState, DeviceError, ServoBus, ServoCommand
from hardware.config import ChannelConfig, MaestroConfig
from hardware.defaults import DEFAULT_PORT

log = logging.getLogger(__name__)

SET_TARGET = 0x84
SET_SPEED = 0x87
SET_ACCELERATION = 0x89
GET_POSITION = 0x90
GET_ERRORS = 0xA1
GO_HOME = 0xA2

MAX_14BIT = 0x3FFF

# Bit number → name, as listed in the user's guide ("Errors").
ERROR_BITS: dict[int, str] = {
    0: "serial_signal_error",
    1: "serial_overrun_error",
    2: "serial_rx_buffer_full",
    3: "serial_crc_error",
    4: "serial_protocol_error",
    5: "serial_timeout_error",
    6: "script_stack_error",
    7: "script_call_stack_error",
    8: "script_program_counter_error",
}
SERIAL_TIMEOUT = ERROR_BITS[5]
SERIAL_TIMEOUT_MEANS = (
    "the Maestro heard no command for its serial timeout and sent the servos to their "
    "home positions"
)


def encode_14bit(value: int) -> bytes:
    """Two 7-bit data bytes, low bits first."""
    if not 0 <= value <= MAX_14BIT:
        raise ValueError(f"value {value} does not fit 14 bits (0..{MAX_14BIT})")
    return bytes((value & 0x7F, (value >> 7) & 0x7F))


def _check_channel(channel: int) -> int:
    if not 0 <= channel <= 0x7F:
        raise ValueError(f"channel {channel} out of range 0..127")
    return channel


def set_target_bytes(channel: int, quarter_us: int) -> bytes:
    return bytes((SET_TARGET, _check_channel(channel))) + encode_14bit(quarter_us)


def set_speed_bytes(channel: int, speed: int) -> bytes:
    return bytes((SET_SPEED, _check_channel(channel))) + encode_14bit(speed)


def set_acceleration_bytes(channel: int, acceleration: int) -> bytes:
    return bytes((SET_ACCELERATION, _check_channel(channel))) + encode_14bit(acceleration)


def get_position_bytes(channel: int) -> bytes:
    return bytes((GET_POSITION, _check_channel(channel)))


def get_errors_bytes() -> bytes:
    return bytes((GET_ERRORS,))


def go_home_bytes() -> bytes:
    return bytes((GO_HOME,))


def decode_errors(value: int) -> tuple[str, ...]:
    """Names of the set error bits (unknown bits as ``error_bit_N``)."""
    names = []
    for bit in range(16):
        if value & (1 << bit):
            names.append(ERROR_BITS.get(bit, f"error_bit_{bit}"))
    return tuple(names)


def us_to_quarter(us: float) -> int:
    return round(float(us) * 4)


SerialFactory = Callable[..., Any]


#: The shortest write timeout. pyserial counts a write as timed out once its timeout has
#: passed since the call began, even when every byte was written (it looks at the clock
#: after the write): with the 0.1 s read timeout as write timeout, a process that the
#: operating system did not run for 0.1 s (a busy machine) turned a delivered command into
#: "write failed" and closed the port. A command's few bytes go into the port's buffer at
#: once; a write that really blocks for this long means a stuck port.
MIN_WRITE_TIMEOUT_S = 1.0


def _open_serial(port: str, baudrate: int, timeout_s: float) -> Any:
    return serial.serial_for_url(
        port,
        baudrate=baudrate,
        timeout=timeout_s,
        write_timeout=max(timeout_s, MIN_WRITE_TIMEOUT_S),
    )


class Maestro:
    """Low-level driver: one method per command. Every target is clamped to the
    channel's configured limits (``ChannelConfig`` defaults when a channel has none) and
    the methods return what was actually sent. Thread-safe (one lock per request)."""

    def __init__(
        self,
        port: str = DEFAULT_PORT,
        *,
        baudrate: int = 9600,
        timeout_s: float = 0.1,
        channels: Mapping[int, ChannelConfig] | None = None,
        serial_factory: SerialFactory = _open_serial,
    ) -> None:
        self.port = port
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.channels: dict[int, ChannelConfig] = dict(channels or {})
        self._factory = serial_factory
        self._ser: Any = None
        self._lock = threading.Lock()

    # -- connection ----------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def connect(self) -> None:
        if self._ser is not None:
            return
        try:
            self._ser = self._factory(self.port, self.baudrate, self.timeout_s)
        except (serial.SerialException, OSError, ValueError) as e:
            self._ser = None
            if not os.path.exists(self.port) or getattr(e, "errno", None) == errno.ENOENT:
                raise DeviceError(
                    f"Maestro serial port {self.port} not found: plug in the controller "
                    "or pass the right port (e.g. --port /dev/ttyACM0)"
                ) from e
            raise DeviceError(
                f"cannot open Maestro serial port {self.port}: {e} "
                "(check permissions, e.g. membership of the dialout group)"
            ) from e
        log.info("Maestro connected on %s", self.port)

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError) as e:
                log.debug("closing %s: %s", self.port, e)

    def __enter__(self) -> Maestro:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- transport -----------------------------------------------------------------------
    def _fail(self, what: str, e: BaseException | None = None) -> DeviceError:
        self.close()
        detail = f": {e}" if e is not None else ""
        return DeviceError(f"Maestro on {self.port}: {what}{detail} (is it still plugged in?)")

    def _write(self, data: bytes) -> None:
        if self._ser is None:
            raise DeviceError(f"Maestro on {self.port} is not connected")
        try:
            n = self._ser.write(data)
            self._ser.flush()
        except (serial.SerialException, OSError, ValueError) as e:
            raise self._fail("write failed", e) from e
        if n is not None and n != len(data):
            raise self._fail(f"short write ({n} of {len(data)} bytes)")

    def _query(self, data: bytes, n: int) -> bytes:
        if self._ser is None:
            raise DeviceError(f"Maestro on {self.port} is not connected")
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as e:
            raise self._fail("read failed", e) from e
        self._write(data)
        try:
            answer = bytes(self._ser.read(n))
        except (serial.SerialException, OSError, ValueError) as e:
            raise self._fail("read failed", e) from e
        if len(answer) != n:
            raise self._fail(f"no answer within {self.timeout_s} s ({len(answer)} of {n} bytes)")
        return answer

    # -- commands ------------------------------------------------------------------------
    def channel_config(self, channel: int) -> ChannelConfig:
        return self.channels.get(channel) or ChannelConfig(channel=channel)

    def set_target_us(self, channel: int, us: float) -> float:
        """Send a target pulse width; returns the µs actually sent (clamped, quantised)."""
        q = us_to_quarter(self.channel_config(channel).clamp_us(us))
        with self._lock:
            self._write(set_target_bytes(channel, q))
        return q / 4.0

    def set_target_deg(self, channel: int, deg: float) -> float:
        """Send a target angle through the channel's mapping; returns the degrees sent."""
        cfg = self.channel_config(channel)
        sent_us = self.set_target_us(channel, cfg.deg_to_us(deg))
        return cfg.us_to_deg(sent_us)

    def set_speed(self, channel: int, speed: int) -> int:
        speed = max(0, min(MAX_14BIT, int(speed)))
        with self._lock:
            self._write(set_speed_bytes(channel, speed))
        return speed

    def set_acceleration(self, channel: int, acceleration: int) -> int:
        acceleration = max(0, min(255, int(acceleration)))
        with self._lock:
            self._write(set_acceleration_bytes(channel, acceleration))
        return acceleration

    def get_position_us(self, channel: int) -> float:
        with self._lock:
            a = self._query(get_position_bytes(channel), 2)
        return (a[0] | (a[1] << 8)) / 4.0

    def get_error_bits(self) -> int:
        """The error register (reading it clears it on the Maestro)."""
        with self._lock:
            a = self._query(get_errors_bytes(), 2)
        return a[0] | (a[1] << 8)

    def get_errors(self) -> tuple[str, ...]:
        return decode_errors(self.get_error_bits())

    def go_home(self) -> None:
        with self._lock:
            self._write(go_home_bytes())


class MaestroBus(ServoBus):
    """The wrist and gripper on a Maestro behind the ``ServoBus`` interface.

    ``apply`` sends both targets, reads the wrist position and the error register; the
    returned ``ArmState`` is unhealthy while any error bit was set. Serial faults raise
    ``DeviceError`` and leave the bus disconnected; ``connect()`` again to recover.
    """

    def __init__(
        self,
        config: MaestroConfig | None = None,
        *,
        serial_factory: SerialFactory = _open_serial,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or MaestroConfig()
        c = self.config
        self.maestro = Maestro(
            c.port,
            baudrate=c.baudrate,
            timeout_s=c.timeout_s,
            channels={c.wrist.channel: c.wrist, c.gripper.channel: c.gripper},
            serial_factory=serial_factory,
        )
        self._clock = clock
        self._last = ArmState(0.0, 0.0, False, clock(), healthy=False, errors=("not connected",))
        #: errors latched before connect(): reported in the next state, then gone
        self._latched: tuple[str, ...] = ()

    @property
    def connected(self) -> bool:
        return self.maestro.is_open

    def connect(self) -> None:
        m = self.maestro
        m.connect()
        c = self.config
        try:
            for ch in (c.wrist, c.gripper):
                m.set_speed(ch.channel, ch.speed)
                m.set_acceleration(ch.channel, ch.acceleration)
            stale = m.get_errors()
        except DeviceError:
            m.close()
            raise
        if stale:
            log.warning("Maestro on %s had latched errors (now cleared): %s", c.port, stale)
        if SERIAL_TIMEOUT in stale:
            log.error("Maestro on %s: %s (while this host was away)", c.port, SERIAL_TIMEOUT_MEANS)
        self._latched = stale

    def close(self) -> None:
        self.maestro.close()
        self._last = ArmState(
            self._last.wrist_deg,
            self._last.wrist_cmd_deg,
            self._last.gripper_closed,
            self._clock(),
            healthy=False,
            errors=("not connected",),
        )

    def apply(self, cmd: ServoCommand) -> ArmState:
        c = self.config
        m = self.maestro
        sent_deg = m.set_target_deg(c.wrist.channel, cmd.wrist_deg)
        m.set_target_us(
            c.gripper.channel, c.gripper_closed_us if cmd.gripper_closed else c.gripper_open_us
        )
        return self._read_state(sent_deg, cmd.gripper_closed)

    def state(self) -> ArmState:
        return self._read_state(self._last.wrist_cmd_deg, self._last.gripper_closed)

    def _read_state(self, sent_deg: float, gripper_closed: bool) -> ArmState:
        c = self.config
        pos_us = self.maestro.get_position_us(c.wrist.channel)
        errors = self.maestro.get_errors()
        if self._latched:
            errors = (*self._latched, *(e for e in errors if e not in self._latched))
            self._latched = ()
        elif SERIAL_TIMEOUT in errors:
            log.error("Maestro on %s: %s", c.port, SERIAL_TIMEOUT_MEANS)
        self._last = ArmState(
            wrist_deg=c.wrist.us_to_deg(pos_us),
            wrist_cmd_deg=sent_deg,
            gripper_closed=gripper_closed,
            t=self._clock(),
            healthy=not errors,
            errors=errors,
        )
        return self._last
