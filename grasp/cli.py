"""``grasp`` — one entry point; each package registers its own subcommands.

A package contributes subcommands with a module exposing
``register(commands: core.cliargs.Commands) -> None``; each subcommand sets ``func``
(called with the parsed ``argparse.Namespace``, returns an exit code). Registering only
builds parsers: a registrar imports nothing heavy (torch, mujoco, the web stack) at module
level or while registering; each command imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from core.cliargs import Commands, HelpFormatter
from core.errors import UserError
from core.logs import setup_logging

# Set before anything imports mujoco: offscreen rendering on the CPU.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

# Modules that contribute subcommands, in the order they appear in --help.
REGISTRARS: tuple[str, ...] = (
    "sim.cli",
    "models.cli.heads",
    "models.cli.adapt",
    "models.cli.backbone",
    "models.cli.experiment",
    "models.cli.robustness",
    "models.cli.density",
    "hardware.cli",
    "server.cli.console",
    "server.cli.study",
    "server.cli.users",
    "server.cli.recording",
)

log = logging.getLogger("grasp")

__all__ = ["HelpFormatter", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="grasp",
        formatter_class=HelpFormatter,
        description=(
            "Grasp Console: vision-assisted prosthetic grasping under shared control.\n\n"
            "examples:\n"
            "  grasp demo                      # the console on the simulated arm\n"
            "  grasp sim render --out view.png # one rendered forearm-camera view\n"
        ),
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    commands = Commands(parser, dest="command", metavar="COMMAND")
    # the group of benchmarks several packages add to
    commands.add_group(
        "bench",
        dest="bench_command",
        help="benchmarks: recognition latency, the console, load, autonomy, keys, experiments",
        description=(
            "Benchmarks (p50/p95 per stage or per event; wall time of an experiment in this\n"
            "process vs on Ray).\n\n"
            "examples:\n"
            "  grasp bench recognizer --model bgru --size 160 --json\n"
            "  grasp bench console --seconds 10\n"
            "  grasp bench experiment --preset tiny --seeds 0,1\n"
        ),
    )
    for name in REGISTRARS:
        module = importlib.import_module(name)
        module.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
