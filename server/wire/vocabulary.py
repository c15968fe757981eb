"""The console's shared vocabulary, defined once: control modes, operator keys, model
names, and the allowed range of every operator setting (θ, override hold, hysteresis,
dwell, manual rate, heartbeat timeout, grasp angles).

Imports no pydantic at module level (the command line's help reads it). The wire
protocol (``server.wire.protocol``), the console configuration (``server.settings``),
the wrist control unit (``server.control.wrist``) and the study code import these; none
of them writes a limit of its own.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, get_args

from models.catalog import BAYESIAN_KINDS, BayesianKind

if TYPE_CHECKING:  # pydantic is imported by the methods that need it: the command
    from pydantic import AfterValidator  # line's help reads this module without it
    from pydantic.config import JsonDict

#: ``shared``: the paper's shared control; ``manual``: autonomy off (θ acts as 1).
Mode = Literal["shared", "manual"]
MODES: tuple[Mode, ...] = get_args(Mode)

#: The operator's keys: gripper (space) and wrist (arrows).
Key = Literal["space", "left", "right"]
KEYS: tuple[Key, ...] = get_args(Key)

#: Models the console runs: the Bayesian heads (``models.catalog``).
ModelName = BayesianKind
MODEL_NAMES: tuple[ModelName, ...] = BAYESIAN_KINDS

AutonomyStateName = Literal["active", "holding", "suspended", "blocked"]


@dataclass(frozen=True)
class Limit:
    """The allowed range of one setting: ``lo ≤ v ≤ hi`` (``lo < v`` when ``lo_open``).

    ``what`` and ``unit`` name it in error messages ("θ must be between 0 and 1, got 1.5").
    """

    lo: float
    hi: float
    what: str
    unit: str = ""
    lo_open: bool = False

    def contains(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        return (self.lo < v if self.lo_open else self.lo <= v) and v <= self.hi

    def message(self, v: float) -> str:
        u = self.unit
        if self.lo_open:
            span = f"above {self.lo:g} and at most {self.hi:g}{u}"
        else:
            span = f"between {self.lo:g} and {self.hi:g}{u}"
        return f"{self.what} must be {span}, got {v:g}{u}"

    def field(self, default: Any = ..., *, description: str | None = None) -> Any:
        """A pydantic ``Field`` with this range (``ge``/``gt`` and ``le``)."""
        from pydantic import Field

        bound = {"gt": self.lo} if self.lo_open else {"ge": self.lo}
        return Field(default, le=self.hi, description=description, **bound)  # type: ignore[call-overload]

    def schema(self) -> JsonDict:
        """The range as JSON-schema keywords (for fields validated by :meth:`validator`)."""
        low = "exclusiveMinimum" if self.lo_open else "minimum"
        return {low: float(self.lo), "maximum": float(self.hi)}

    def validator(self) -> AfterValidator:
        """An after-validator that refuses (never clamps) out-of-range values."""
        from pydantic import AfterValidator
        from pydantic_core import PydanticCustomError

        def check(v: float) -> float:
            if not self.contains(v):
                raise PydanticCustomError("out_of_range", "{msg}", {"msg": self.message(v)})
            return v

        return AfterValidator(check)

    def checked(self, v: float, error: Callable[[str], Exception]) -> float:
        """``v`` when in range; otherwise raise ``error(message)``."""
        if not self.contains(v):
            raise error(self.message(v))
        return v


THRESHOLD = Limit(0.0, 1.0, "θ")
SUSPEND_S = Limit(0.0, 60.0, "override hold", " s")
HYSTERESIS = Limit(0.0, 0.5, "hysteresis")
DWELL_FRAMES = Limit(1, 30, "dwell_frames")
MANUAL_RATE_DEG_S = Limit(0.0, 720.0, "manual wrist rate", " deg/s", lo_open=True)
HEARTBEAT_TIMEOUT_S = Limit(0.0, 5.0, "heartbeat timeout", " s", lo_open=True)
GRASP_ANGLE_DEG = Limit(-90.0, 90.0, "grasp angle", " deg")
