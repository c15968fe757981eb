"""``grasp servo ...``: bench commands for a real Pololu Maestro."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TYPE_CHECKING

from core.cliargs import Commands, HelpFormatter
from core.errors import UserError
from hardware.defaults import DEFAULT_PORT

if TYPE_CHECKING:
    from hardware.config import ChannelConfig
    from hardware.maestro import Maestro


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", default=DEFAULT_PORT, help="the Maestro's command serial port")
    p.add_argument("--baud", type=int, default=9600, help="baud rate (ignored by USB ports)")
    p.add_argument("--timeout", type=float, default=0.2, help="answer timeout in seconds")


def _channel(p: argparse.ArgumentParser) -> None:
    p.add_argument("--channel", type=int, required=True, help="servo channel number (0-23)")


def _open(args: argparse.Namespace, channels: dict[int, ChannelConfig] | None = None) -> Maestro:
    from hardware.base import DeviceError
    from hardware.maestro import Maestro

    if not 0 <= args.timeout <= 10:
        raise UserError("--timeout must be between 0 and 10 seconds")
    m = Maestro(args.port, baudrate=args.baud, timeout_s=args.timeout, channels=channels)
    try:
        m.connect()
    except DeviceError as e:
        raise UserError(str(e)) from e
    return m


def _run(args: argparse.Namespace, body: Callable[[Maestro], int]) -> int:
    from pydantic import ValidationError

    from hardware.base import DeviceError
    from hardware.config import ChannelConfig

    if hasattr(args, "channel") and not 0 <= args.channel <= 23:
        raise UserError(f"--channel must be 0..23, got {args.channel}")
    channels = None
    if getattr(args, "us", None) is not None:
        try:
            cfg = ChannelConfig(
                channel=args.channel,
                min_us=args.min_us,
                max_us=args.max_us,
                neutral_us=min(max(1500.0, args.min_us), args.max_us),
            )
        except ValidationError as e:
            raise UserError(f"bad pulse limits: {e.errors()[0]['msg']}") from e
        channels = {args.channel: cfg}
    m = _open(args, channels)
    try:
        return body(m)
    except DeviceError as e:
        raise UserError(str(e)) from e
    finally:
        m.close()


def _cmd_set(args: argparse.Namespace) -> int:
    def body(m: Maestro) -> int:
        sent = m.set_target_us(args.channel, args.us)
        note = "" if sent == args.us else f" (clamped from {args.us:g})"
        print(f"channel {args.channel}: target {sent:g} us{note}")
        return 0

    return _run(args, body)


def _cmd_get(args: argparse.Namespace) -> int:
    def body(m: Maestro) -> int:
        print(f"{m.get_position_us(args.channel):g}")
        return 0

    return _run(args, body)


def _cmd_errors(args: argparse.Namespace) -> int:
    from hardware.maestro import decode_errors

    def body(m: Maestro) -> int:
        bits = m.get_error_bits()
        names = decode_errors(bits)
        print(f"0x{bits:04x} " + (", ".join(names) if names else "no errors"))
        return 1 if names else 0

    return _run(args, body)


def register(subparsers: Commands) -> None:
    fmt = HelpFormatter
    servo = subparsers.add_parser(
        "servo",
        help="bench commands for a Pololu Maestro servo controller",
        formatter_class=fmt,
        description=(
            "Talk to a Pololu Maestro over its command port (compact protocol).\n\n"
            "examples:\n"
            "  grasp servo set --port /dev/ttyACM0 --channel 0 --us 1500\n"
            "  grasp servo get --port /dev/ttyACM0 --channel 0\n"
            "  grasp servo errors --port /dev/ttyACM0\n"
        ),
    )
    sub = servo.add_subparsers(dest="servo_command", metavar="SUBCOMMAND", required=True)

    p = sub.add_parser(
        "set",
        help="set a channel's target pulse width",
        formatter_class=fmt,
        description=(
            "Send Set Target (0x84). The pulse is clamped to [--min-us, --max-us];\n"
            "the command prints what it actually sent.\n\n"
            "examples:\n"
            "  grasp servo set --channel 0 --us 1500              # centre the wrist\n"
            "  grasp servo set --port /dev/ttyACM1 --channel 1 --us 1800 --max-us 2200\n"
        ),
    )
    _common(p)
    _channel(p)
    p.add_argument("--us", type=float, required=True, help="target pulse width in microseconds")
    p.add_argument("--min-us", type=float, default=1000.0, help="lowest pulse allowed")
    p.add_argument("--max-us", type=float, default=2000.0, help="highest pulse allowed")
    p.set_defaults(func=_cmd_set)

    p = sub.add_parser(
        "get",
        help="print a channel's current pulse width in microseconds",
        formatter_class=fmt,
        description=(
            "Send Get Position (0x90) and print the answer in microseconds.\n\n"
            "examples:\n"
            "  grasp servo get --channel 0\n"
            "  grasp servo get --port /dev/ttyACM1 --channel 5\n"
        ),
    )
    _common(p)
    _channel(p)
    p.set_defaults(func=_cmd_get)

    p = sub.add_parser(
        "errors",
        help="read (and clear) the Maestro's error register",
        formatter_class=fmt,
        description=(
            "Send Get Errors (0xA1), print the register and the names of the set bits.\n"
            "Exits 1 when any error bit was set.\n\n"
            "examples:\n"
            "  grasp servo errors\n"
            "  grasp servo errors --port /dev/ttyACM1\n"
        ),
    )
    _common(p)
    p.set_defaults(func=_cmd_errors)
