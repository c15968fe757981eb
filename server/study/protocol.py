"""The user-study protocol (paper Section III-E), as data.

Table layout: six X marks in two rows × three columns. The *near* row (closer to the
participant) holds marks ``N1 N2 N3`` from left to right, the *far* row ``F1 F2 F3``.

Objects: the three defined targets of the simulated scene with grasp angles 0°, 45° and
90° — bottle (0°), mug (45°), box (90°). The fourth defined target (ball, −45°) is not
used in the study.

A session: the three objects start on the near row, in the session's *permutation* of
locations (``permutation[k]`` = the near-row column, 0..2, of object ``k``). The
participant moves them to the far row and back, six grasp-and-place actions in this fixed
order:

1–3. near → far, columns left to right: the object on ``N1`` to ``F1``, ``N2`` to
     ``F2``, ``N3`` to ``F3``;
4–6. far → near, columns left to right: ``F1`` to ``N1``, ``F2`` to ``N2``, ``F3`` to
     ``N3``.

Schedule of a participant (24 sessions): 12 per control mode (shared, manual), each
mode's 12 being two *sets* of all six permutations of the three objects' locations,
each set in its own seeded random order. Blocks of six sessions follow an ABBA order:
``A set 1, B set 1, B set 2, A set 2``, where A is the participant's first mode.
Counterbalancing alternates by participant index: even indices (0, 2, …) start with
shared control, odd indices with manual control, so over any pair of participants each
mode is first once and each mode's mean serial position is the same.

Dual task: every session gets a start number drawn uniformly from 80..100 (inclusive)
with the participant's seed; the participant counts backward in steps of 2 from it
(:func:`counting_sequence`), the clinician records counting errors.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from server.wire.vocabulary import MODES, Mode

N_COLUMNS = 3
ACTIONS_PER_SESSION = 2 * N_COLUMNS
SETS_PER_MODE = 2
SESSIONS_PER_MODE = SETS_PER_MODE * 6  # two sets of the 3! permutations
SESSIONS_PER_PARTICIPANT = 2 * SESSIONS_PER_MODE
START_NUMBER_RANGE: tuple[int, int] = (80, 100)  # inclusive
COUNT_STEP = 2

NEAR_MARKS: tuple[str, ...] = tuple(f"N{c + 1}" for c in range(N_COLUMNS))
FAR_MARKS: tuple[str, ...] = tuple(f"F{c + 1}" for c in range(N_COLUMNS))
MARKS: tuple[str, ...] = NEAR_MARKS + FAR_MARKS

#: All orderings of the three objects' near-row columns.
PERMUTATIONS: tuple[tuple[int, int, int], ...] = tuple(
    (a, b, c) for a, b, c in itertools.permutations(range(N_COLUMNS))
)


@dataclass(frozen=True)
class StudyObject:
    """One study object: its name, grasp angle and class index in ``sim.scene``."""

    index: int  # 0..2 within the study
    name: str
    grasp_angle_deg: float
    target: int  # class index in sim.scene.DEFINED_TARGETS / the recognizer


def _objects() -> tuple[StudyObject, ...]:
    from sim.scene import DEFINED_TARGETS

    out = []
    for i, name in enumerate(("bottle", "mug", "box")):
        k = next(j for j, o in enumerate(DEFINED_TARGETS) if o.name == name)
        out.append(StudyObject(i, name, float(DEFINED_TARGETS[k].grasp_angle_deg), k))
    return tuple(out)


OBJECTS: tuple[StudyObject, ...] = _objects()


@dataclass(frozen=True)
class Action:
    """One grasp-and-place action of a session."""

    step: int  # 0..5
    object: StudyObject
    from_mark: str
    to_mark: str
    column: int  # 0..2

    @property
    def instruction(self) -> str:
        return (
            f"Move the {self.object.name} ({self.object.grasp_angle_deg:g}°) "
            f"from {self.from_mark} to {self.to_mark}"
        )


def check_permutation(permutation: tuple[int, ...] | list[int]) -> tuple[int, int, int]:
    p = tuple(int(x) for x in permutation)
    if sorted(p) != list(range(N_COLUMNS)):
        raise ValueError(f"permutation must order the columns 0, 1, 2; got {list(p)}")
    return (p[0], p[1], p[2])


def session_actions(permutation: tuple[int, ...] | list[int]) -> list[Action]:
    """The six actions of a session whose objects start at ``permutation``."""
    p = check_permutation(permutation)
    at_column = {col: OBJECTS[k] for k, col in enumerate(p)}
    out: list[Action] = []
    for c in range(N_COLUMNS):
        out.append(Action(len(out), at_column[c], NEAR_MARKS[c], FAR_MARKS[c], c))
    for c in range(N_COLUMNS):
        out.append(Action(len(out), at_column[c], FAR_MARKS[c], NEAR_MARKS[c], c))
    return out


def near_row_objects(permutation: tuple[int, ...] | list[int]) -> list[str]:
    """The objects on the near-row marks ``N1 N2 N3`` (left to right) at the start."""
    p = check_permutation(permutation)
    at_column = {col: OBJECTS[k].name for k, col in enumerate(p)}
    return [at_column[c] for c in range(N_COLUMNS)]


def counting_sequence(start: int, n: int) -> list[int]:
    """The first ``n`` numbers of the dual task from ``start``: start, start−2, …"""
    return [start - COUNT_STEP * i for i in range(n)]


def first_mode(participant_index: int) -> Mode:
    """Mode order alternates by participant index: even → shared first."""
    if participant_index < 0:
        raise ValueError("participant index must be >= 0")
    return MODES[participant_index % 2]


@dataclass(frozen=True)
class SessionPlan:
    """One scheduled session."""

    ordinal: int  # 0..23: position in the participant's schedule
    mode: Mode
    set_index: int  # 0 or 1: which set of the six permutations
    permutation: tuple[int, int, int]
    start_number: int

    def actions(self) -> list[Action]:
        return session_actions(self.permutation)


def participant_schedule(participant_index: int, seed: int) -> list[SessionPlan]:
    """The 24 sessions of participant ``participant_index``, reproducible from ``seed``."""
    a = first_mode(participant_index)
    b: Mode = "manual" if a == "shared" else "shared"
    blocks: list[tuple[Mode, int]] = [(a, 0), (b, 0), (b, 1), (a, 1)]  # ABBA
    rng = np.random.default_rng([int(seed), int(participant_index)])
    lo, hi = START_NUMBER_RANGE
    out: list[SessionPlan] = []
    for mode, set_index in blocks:
        order = rng.permutation(len(PERMUTATIONS))
        for j in order:
            out.append(
                SessionPlan(
                    ordinal=len(out),
                    mode=mode,
                    set_index=set_index,
                    permutation=PERMUTATIONS[int(j)],
                    start_number=int(rng.integers(lo, hi + 1)),
                )
            )
    return out
