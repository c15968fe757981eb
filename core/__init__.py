"""Shared value types and small utilities used by every package.

``core`` imports nothing else from the project, so any package may depend on it.
"""

from typing import Any

from core.errors import UserError

__all__ = ["Frame", "UserError"]


def __getattr__(name: str) -> Any:
    # Frame needs numpy: loaded on first use, so `import core.cliargs` stays light.
    if name == "Frame":
        from core.frame import Frame

        return Frame
    raise AttributeError(f"module 'core' has no attribute {name!r}")
