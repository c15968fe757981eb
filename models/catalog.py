"""What the models package offers, by name and by file, for the command line to list before
anything heavy is loaded: the recognition head kinds (:mod:`models.heads` builds them), the
extra inputs a head can take (:mod:`models.train`), the backbone architectures
(:mod:`models.weights`) and the shipped checkpoint files. This module imports no model code."""

from __future__ import annotations

from pathlib import Path

#: Recognition head kinds: Bayesian MLP / GRU (MC dropout + aleatoric unit) and baselines.
HEAD_KINDS: tuple[str, ...] = ("bmlp", "bgru", "mlp", "gru")

#: Inputs a head can take next to the backbone features.
EXTRA_INPUTS: tuple[str, ...] = ("velocity",)

ARCH = "mobilenet_v2"  # the architecture of version-1 files and of plain imports
LITE0 = "efficientnet_lite0"
#: Backbone architectures (``models.weights.ARCHS`` says how to build each).
BACKBONE_ARCHS: tuple[str, ...] = (ARCH, LITE0)

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
# The shipped default: EfficientNet-Lite0 with the packaged ImageNet weights.
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "backbone.pt"
# The paper's architecture, pretrained offline on simulated renders (``grasp pretrain``).
SIM_PRETRAINED_CHECKPOINT = CHECKPOINT_DIR / "mobilenet_v2-sim.pt"
