"""The settings of an offline pretraining run (:mod:`models.backbone.pretrain`), with their checks.
A module of its own so that the command line can show the defaults without loading torch."""

from __future__ import annotations

from dataclasses import dataclass

from core.errors import UserError


@dataclass(frozen=True)
class PretrainConfig:
    seed: int = 0
    images: int = 5000
    epochs: int = 7
    size: int = 128
    batch: int = 48
    lr: float = 2e-3
    weight_decay: float = 4e-5
    label_smoothing: float = 0.1
    val_fraction: float = 0.1
    warmup_fraction: float = 0.05
    threads: int | None = None
    max_minutes: float | None = None
    stop_after: int | None = None  # end after this epoch (the schedule still spans ``epochs``)

    def check(self) -> None:
        if self.images < 4:
            raise UserError(f"--images {self.images}: need at least 4 images")
        if self.epochs < 1:
            raise UserError(f"--epochs {self.epochs}: need at least 1 epoch")
        if not 32 <= self.size <= 512:
            raise UserError(f"--size {self.size}: choose an input size in [32, 512]")
        if self.batch < 2:
            raise UserError(f"--batch {self.batch}: batch norm needs at least 2 images")
        if not 0.0 < self.val_fraction < 0.5:
            raise UserError(f"--val-fraction {self.val_fraction}: choose a value in (0, 0.5)")
        if self.stop_after is not None and not 1 <= self.stop_after <= self.epochs:
            raise UserError(f"--stop-after {self.stop_after}: choose an epoch in 1..{self.epochs}")
        if self.lr <= 0:
            raise UserError(f"--lr {self.lr}: must be positive")
