"""Pieces every package's subcommands share: the help formatter, the command tree packages
add to, argument types and the arguments several commands define (``--seed``)."""

from __future__ import annotations

import argparse
import copy
from collections.abc import Iterator
from typing import Any


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps example blocks in descriptions as written and shows defaults. A
    :class:`LazyChoices` argument's names are not listed (argparse would join them for every
    help text, importing their heavy module) unless its help asks for ``%(choices)s``."""

    def _expand_help(self, action: argparse.Action) -> str:
        if isinstance(action.choices, LazyChoices) and "%(choices)" not in (action.help or ""):
            action = copy.copy(action)
            action.choices = None
        return super()._expand_help(action)


class Commands:
    """A level of ``grasp`` subcommands: packages add commands with :meth:`add_parser` (as
    on argparse's subparsers) and reach a shared group such as ``bench`` with :meth:`group`."""

    def __init__(self, parser: argparse.ArgumentParser, *, dest: str, metavar: str) -> None:
        self.parser = parser
        self._sub = parser.add_subparsers(dest=dest, metavar=metavar)
        self._groups: dict[str, Commands] = {}

    def add_parser(self, name: str, **kwargs: Any) -> argparse.ArgumentParser:
        """A new subcommand ``name`` (``help``, ``description``, ... as for argparse)."""
        kwargs.setdefault("formatter_class", HelpFormatter)
        return self._sub.add_parser(name, **kwargs)

    def add_group(self, name: str, *, dest: str, **kwargs: Any) -> Commands:
        """A subcommand that holds subcommands of its own; without one it prints its help."""
        p = self.add_parser(name, **kwargs)
        group = Commands(p, dest=dest, metavar="WHAT")

        def show_help(_: argparse.Namespace) -> int:
            p.print_help()
            return 2

        p.set_defaults(func=show_help)
        self._groups[name] = group
        return group

    def group(self, name: str) -> Commands:
        """The group ``name`` made by :meth:`add_group` (KeyError when there is none)."""
        return self._groups[name]


def comma_list(text: str) -> tuple[str, ...]:
    """The names of a comma-separated list (``"a, b,"`` → ``("a", "b")``)."""
    return tuple(s.strip() for s in text.split(",") if s.strip())


def positive_int(v: str) -> int:
    """argparse type: an integer ≥ 1."""
    try:
        n = int(v)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{v!r} is not an integer") from e
    if n < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return n


def seed_int(v: str) -> int:
    """argparse type: a random seed, an integer ≥ 0."""
    try:
        n = int(v)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{v!r} is not an integer") from e
    if n < 0:
        raise argparse.ArgumentTypeError(f"seed {v} must be >= 0")
    return n


def add_seed(p: argparse.ArgumentParser, *, default: int | None = 0, help: str) -> None:
    """``--seed N``: a non-negative integer; ``help`` says what it seeds."""
    p.add_argument("--seed", type=seed_int, default=default, metavar="N", help=help)


class LazyChoices:
    """``choices=`` for names that live in a heavy module: the module is imported only when
    a value is checked (give the argument a ``metavar`` so ``--help`` does not list them)."""

    def __init__(self, module: str, attr: str) -> None:
        self.module, self.attr = module, attr

    def _names(self) -> list[str]:
        import importlib

        return sorted(getattr(importlib.import_module(self.module), self.attr))

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())
