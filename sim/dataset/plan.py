"""Which trials a split holds and where each trial's randomness comes from.

Each trial draws its randomness from ``(seed, split, trial index)``, so the same seed gives
the same data and splits do not depend on each other.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from core.errors import UserError
from sim import scene
from sim.presets import ALL_SPLITS, Preset, recipe
from sim.trajectories import (
    GRASP_ORIENTATIONS,
    N_SEATS,
    Layout,
    Trajectory,
    human_trial,
    synthetic_trial,
)

_PERM_SHUFFLE_SEED = 20200424


@dataclass(frozen=True)
class TrialSpec:
    """Everything that defines one trial; its randomness comes from (seed, split, index)."""

    split: str
    index: int
    kind: str
    background: str
    permutation: tuple[int, int, int, int]
    target_slot: int
    undefined: bool
    allow_f: bool
    artifact_rate: float
    seat: int = -1
    orientation: str = ""


def shuffled_permutations() -> list[tuple[int, int, int, int]]:
    """The 24 permutations in a fixed shuffled order (presets use the first n)."""
    perms = scene.permutations()
    order = np.random.default_rng(_PERM_SHUFFLE_SEED).permutation(len(perms))
    return [perms[int(i)] for i in order]


def _backgrounds(preset: Preset, which: str) -> list[str]:
    if which == "heldout":
        return [scene.HELDOUT_BACKGROUND]
    return list(scene.TRAIN_BACKGROUNDS[: preset.train_backgrounds])


def plan_split(preset: Preset, name: str, seed: int) -> list[TrialSpec]:
    """The trials of split ``name`` in generation order (background, set, permutation, slot)."""
    rec = recipe(name)
    perms = shuffled_permutations()
    cells: list[tuple[str, tuple[int, int, int, int], int]] = []
    if rec.source in ("train", "val"):
        val_wanted = rec.source == "val"
        if not 0 < preset.val_per_target < preset.trials_per_target_pool():
            raise UserError(
                f"preset {preset.name}: val_per_target must be between 1 and "
                f"{preset.trials_per_target_pool() - 1}"
            )
        for b, bg in enumerate(_backgrounds(preset, "train")):
            pool = [
                (s, p)
                for s in range(preset.sets_per_background)
                for p in perms[: preset.permutations]
            ]
            for k in range(scene.N_SLOTS):
                split_rng = np.random.default_rng([seed, _code("trainval"), b, k])
                val_idx = set(split_rng.permutation(len(pool))[: preset.val_per_target].tolist())
                for i, (_, p) in enumerate(pool):
                    if (i in val_idx) == val_wanted:
                        cells.append((bg, p, p.index(k)))
        cells.sort(key=lambda c: scene.BACKGROUNDS.index(c[0]))
    elif rec.source == "test":
        for bg in _backgrounds(preset, rec.backgrounds):
            for p in perms[: preset.test_permutations]:
                for slot in range(scene.N_SLOTS):
                    cells.append((bg, p, slot))
    else:  # insf: a few training trials per target, spread over the training backgrounds
        bgs = _backgrounds(preset, "train")
        pick = np.random.default_rng([seed, _code("insf")])
        for k in range(scene.N_SLOTS):
            for j in range(preset.insf_per_target):
                p = perms[int(pick.integers(preset.permutations))]
                cells.append((bgs[j % len(bgs)], p, p.index(k)))
        cells.sort(key=lambda c: scene.BACKGROUNDS.index(c[0]))
    specs = []
    for i, (bg, p, slot) in enumerate(cells):
        grtj = rec.kind == "grtj"
        specs.append(
            TrialSpec(
                split=name,
                index=i,
                kind=rec.kind,
                background=bg,
                permutation=p,
                target_slot=slot,
                undefined=rec.undefined,
                allow_f=rec.allow_f,
                artifact_rate=rec.artifact_rate,
                seat=i % N_SEATS if grtj else -1,
                orientation=GRASP_ORIENTATIONS[(i // N_SEATS) % 2] if grtj else "",
            )
        )
    return specs


def splits_for(preset: Preset) -> list[str]:
    return [s for s in ALL_SPLITS if preset.grtj or recipe(s).kind == "sytj"]


def _code(name: str) -> int:
    return zlib.crc32(name.encode())


def trial_rng(seed: int, spec: TrialSpec) -> np.random.Generator:
    return np.random.default_rng([seed, _code(spec.split), spec.index])


def make_trajectory(
    spec: TrialSpec, rng: np.random.Generator, layout: Layout, fps: float
) -> Trajectory:
    if spec.kind == "grtj":
        return human_trial(
            spec.target_slot,
            rng,
            seat=spec.seat,
            orientation=spec.orientation,
            layout=layout,
            fps=fps,
        )
    return synthetic_trial(spec.target_slot, rng, allow_f=spec.allow_f, layout=layout, fps=fps)
