"""``grasp users add|list|disable``: console accounts in the console database.

There are no default accounts: the first admin is made here. Passwords are read from the
terminal (twice) or, for scripts, from standard input with ``--password-stdin``; they are
never taken as a command-line argument (it would land in the shell history and ``ps``).
"""

from __future__ import annotations

import argparse
import getpass
import sys
from typing import Any

from core.cliargs import Commands, HelpFormatter
from core.errors import UserError
from server.auth.roles import ROLES


def _auth(args: argparse.Namespace) -> Any:
    from server.auth.service import open_auth
    from server.settings import load_config

    overrides = {"database_url": getattr(args, "database_url", None)}
    return open_auth(load_config(getattr(args, "config", None), overrides))


def _read_password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        line = sys.stdin.readline()
        if not line:
            raise UserError("--password-stdin: nothing on standard input; pipe the password in")
        return line.rstrip("\r\n")
    if not sys.stdin.isatty():
        raise UserError("no terminal to ask for the password: use --password-stdin")
    first = getpass.getpass(f"password for {args.username}: ")
    second = getpass.getpass("again: ")
    if first != second:
        raise UserError("the two passwords differ; run the command again")
    return first


def cmd_add(args: argparse.Namespace) -> int:
    from server.auth.passwords import check_password_policy
    from server.auth.users import check_role, check_username

    check_username(args.username)
    check_role(args.role)
    password = _read_password(args)
    check_password_policy(password)
    auth = _auth(args)
    try:
        auth.add_user(args.username, password, args.role, by=None)
    finally:
        auth.close()
    print(f"added {args.role} {args.username}")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    auth = _auth(args)
    try:
        users = auth.users.list()
    finally:
        auth.close()
    if not users:
        print("no users; add the first admin with: grasp users add NAME --role admin")
        return 0
    width = max(len(u.username) for u in users)
    for u in users:
        state = "disabled" if u.disabled else "enabled"
        created = u.created_at.strftime("%Y-%m-%d %H:%M")
        print(f"{u.username:<{width}}  {u.role:<9}  {state:<8}  created {created}")
    return 0


def cmd_disable(args: argparse.Namespace) -> int:
    auth = _auth(args)
    try:
        auth.disable_user(args.username, by=None)
    finally:
        auth.close()
    print(f"disabled {args.username}: its sessions stop working at their next request")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--database",
        dest="database_url",
        default=None,
        help="SQLAlchemy URL of the console database (default: the console's)",
    )
    p.add_argument("--config", default=None, help="console config file (for database_url)")


def register(sub: Commands) -> None:
    fmt = HelpFormatter
    usub = sub.add_group(
        "users",
        dest="users_command",
        help="console accounts: add, list, disable",
        formatter_class=fmt,
        description=(
            "Console accounts (roles: admin, clinician, operator, observer).\n"
            "There are no default accounts: add the first admin here.\n\n"
            "examples:\n"
            "  grasp users add alice --role admin\n"
            "  grasp users list\n"
        ),
    )

    p = usub.add_parser(
        "add",
        help="add an account (asks for the password twice)",
        formatter_class=fmt,
        description=(
            "Add an account. The password is asked for twice on the terminal, or read\n"
            "from one line of standard input with --password-stdin.\n\n"
            "examples:\n"
            "  grasp users add alice --role admin\n"
            "  printf '%s\\n' \"$PASS\" | grasp users add bob --role observer --password-stdin\n"
        ),
    )
    p.add_argument("username", help="lower-case letters, digits, '.', '_', '-'")
    p.add_argument("--role", required=True, choices=ROLES, help="what the account may do")
    p.add_argument(
        "--password-stdin", action="store_true", help="read the password from standard input"
    )
    _common(p)
    p.set_defaults(func=cmd_add)

    p = usub.add_parser(
        "list",
        help="list the accounts",
        formatter_class=fmt,
        description="List the accounts and their roles.\n\nexamples:\n  grasp users list\n",
    )
    _common(p)
    p.set_defaults(func=cmd_list)

    p = usub.add_parser(
        "disable",
        help="disable an account (its sessions stop working)",
        formatter_class=fmt,
        description=(
            "Disable an account: it can no longer log in and its open sessions are\n"
            "refused at their next request.\n\n"
            "examples:\n"
            "  grasp users disable bob\n"
        ),
    )
    p.add_argument("username")
    _common(p)
    p.set_defaults(func=cmd_disable)
