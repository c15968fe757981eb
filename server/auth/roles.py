"""The roles a console account can hold (this module imports nothing heavy, so the command
line can offer them without loading the database layer)."""

from __future__ import annotations

from typing import Literal, get_args

#: A role, as the API and the browser name it.
Role = Literal["admin", "clinician", "operator", "observer"]

#: Roles a user can hold, most to least privileged.
ROLES: tuple[str, ...] = get_args(Role)
