"""Defaults that the command line shows before pydantic or pyserial is loaded."""

from __future__ import annotations

#: The Maestro's command serial port on Linux (the first USB CDC ACM device).
DEFAULT_PORT = "/dev/ttyACM0"
