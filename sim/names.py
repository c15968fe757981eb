"""Names of the simulated world's parts that the command line lists before anything heavy
is loaded: the backgrounds and which of them is held out. This module imports nothing;
:mod:`sim.scene` defines each background and checks it against these names."""

from __future__ import annotations

#: The backgrounds of Section IV-B, by name (:func:`sim.scene.background` describes each).
BACKGROUNDS: tuple[str, ...] = ("bg0", "bg1", "bg2", "bg3", "bg4")
#: The background that never appears in training or validation (UfBg test set).
HELDOUT_BACKGROUND: str = "bg4"
TRAIN_BACKGROUNDS: tuple[str, ...] = tuple(b for b in BACKGROUNDS if b != HELDOUT_BACKGROUND)
