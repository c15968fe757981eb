"""Dataset presets: how many trials of which kind go into which split (Section IV-B).

The ``paper`` preset follows the paper: per training background four sets of the 24
permutations, i.e. 96 trials per target, split 85 train / 11 validation per target; each
test set one set of the 24 permutations per background; InSf five training trials per
target. ``quick`` and ``tiny`` keep the structure and scale the counts, image size and frame
rate down.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from core.errors import UserError

#: Share of frames that get an artifact (Section IV-B): the training splits and "noisy".
TRAIN_RATE = 0.10
NOISY_RATE = 0.80

#: Split names, in generation order. ``kind`` of each: the trajectory generator it uses.
SYTJ_SPLITS: tuple[str, ...] = ("train", "val", "clean", "noisy", "ufbg", "udtg", "insf_train")
GRTJ_SPLITS: tuple[str, ...] = (
    "grtj_train",
    "grtj_val",
    "grtj_clean",
    "grtj_noisy",
    "grtj_ufbg",
    "grtj_udtg",
)
ALL_SPLITS: tuple[str, ...] = SYTJ_SPLITS + GRTJ_SPLITS


@dataclass(frozen=True)
class SplitRecipe:
    """What one split contains.

    ``source``: "trainval" (drawn from the per-background pool of ``sets`` × permutations ×
    targets and divided into train/val), "test" (one set of permutations, one trial per
    slot) or "insf" (a few training trials per target).
    """

    name: str
    kind: str  # "sytj" | "grtj"
    source: str  # "train" | "val" | "test" | "insf"
    backgrounds: str  # "train" | "heldout"
    undefined: bool
    allow_f: bool
    artifact_rate: float


def recipe(name: str) -> SplitRecipe:
    """The recipe of split ``name`` (one of :data:`ALL_SPLITS`)."""
    kind = "grtj" if name.startswith("grtj_") else "sytj"
    base = name.removeprefix("grtj_")
    table: dict[str, tuple[str, str, bool, bool, float]] = {
        # base: (source, backgrounds, undefined, allow_f, artifact_rate)
        "train": ("train", "train", False, False, TRAIN_RATE),
        "val": ("val", "train", False, False, TRAIN_RATE),
        "insf_train": ("insf", "train", False, False, TRAIN_RATE),
        "clean": ("test", "train", False, True, 0.0),
        "noisy": ("test", "train", False, True, NOISY_RATE),
        "ufbg": ("test", "heldout", False, True, 0.0),
        "udtg": ("test", "train", True, True, 0.0),
    }
    if base not in table or name not in ALL_SPLITS:
        raise UserError(f"unknown split {name!r}; choose from {', '.join(ALL_SPLITS)}")
    source, bgs, undefined, allow_f, rate = table[base]
    return SplitRecipe(name, kind, source, bgs, undefined, allow_f, rate)


@dataclass(frozen=True)
class Preset:
    """Sizes of a dataset. ``permutations`` takes the first n of a fixed shuffle of the 24."""

    name: str
    size: int  # image side, pixels
    fps: float
    train_backgrounds: int  # how many of the four training backgrounds
    sets_per_background: int  # sets of permutations in the train/val pool
    permutations: int  # permutations per set (24 = all)
    val_per_target: int  # per background; the rest of the pool is training data
    test_permutations: int  # permutations in each test set, per background
    insf_per_target: int
    storage: str  # "jpeg" | "raw"
    jpeg_quality: int = 90
    shard_frames: int = 2000
    grtj: bool = True

    def trials_per_target_pool(self) -> int:
        return self.sets_per_background * self.permutations

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        name="tiny",
        size=32,
        fps=8.0,
        train_backgrounds=2,
        sets_per_background=1,
        permutations=3,
        val_per_target=1,
        test_permutations=2,
        insf_per_target=2,
        storage="raw",
        shard_frames=500,
    ),
    "quick": Preset(
        name="quick",
        size=96,
        fps=15.0,
        train_backgrounds=4,
        sets_per_background=1,
        permutations=8,
        val_per_target=2,
        test_permutations=4,
        insf_per_target=5,
        storage="jpeg",
    ),
    "paper": Preset(
        name="paper",
        size=224,
        fps=30.0,
        train_backgrounds=4,
        sets_per_background=4,
        permutations=24,
        val_per_target=11,
        test_permutations=24,
        insf_per_target=5,
        storage="jpeg",
    ),
}


def get_preset(name: str, *, size: int | None = None) -> Preset:
    """Preset ``name``, optionally with another image size; UserError for unknown names."""
    try:
        p = PRESETS[name]
    except KeyError:
        raise UserError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
    if size is not None:
        if not 16 <= size <= 1024:
            raise UserError(f"--size must be between 16 and 1024 pixels; got {size}")
        p = dataclasses.replace(p, size=int(size))
    return p
