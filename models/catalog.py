"""What the models package offers, by name and by file, for the command line to list before
anything heavy is loaded: the recognition head kinds (:mod:`models.inference.heads` builds
them), the extra inputs a head can take (:mod:`models.training.train`), the backbone
architectures (:mod:`models.backbone.weights`) and the shipped checkpoint files. This module
imports no model code."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

#: Recognition head kinds (Section IV-A): Bayesian MLP / GRU (MC dropout + aleatoric unit)
#: and their deterministic baselines. One spelling, lower case, everywhere (checkpoints,
#: CLIs, the console's wire protocol); reports print :func:`display_name` (``BMLP``).
HeadKind = Literal["bmlp", "bgru", "mlp", "gru"]
HEAD_KINDS: tuple[HeadKind, ...] = get_args(HeadKind)

#: The heads with MC dropout and an aleatoric output: the ones the console can run
#: (autonomy needs the three uncertainties and the calibration network).
BayesianKind = Literal["bmlp", "bgru"]
BAYESIAN_KINDS: tuple[BayesianKind, ...] = get_args(BayesianKind)

assert set(BAYESIAN_KINDS) <= set(HEAD_KINDS)


def display_name(kind: str) -> str:
    """How reports and tables print a head kind: ``bmlp`` → ``BMLP``."""
    return kind.upper()


#: Inputs a head can take next to the backbone features.
EXTRA_INPUTS: tuple[str, ...] = ("velocity",)

#: How a backbone can run (``models.backbone.extractor`` describes each).
BACKBONE_RUNTIMES: tuple[str, ...] = ("auto", "onnx", "onnx-int8", "torch")

ARCH = "mobilenet_v2"  # the architecture of version-1 files and of plain imports
LITE0 = "efficientnet_lite0"
#: Backbone architectures (``models.backbone.weights.ARCHS`` says how to build each).
BACKBONE_ARCHS: tuple[str, ...] = (ARCH, LITE0)

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoints"
# The shipped default: EfficientNet-Lite0 with the packaged ImageNet weights.
DEFAULT_CHECKPOINT = CHECKPOINT_DIR / "backbone.pt"
# The paper's architecture, pretrained offline on simulated renders (``grasp pretrain``).
SIM_PRETRAINED_CHECKPOINT = CHECKPOINT_DIR / "mobilenet_v2-sim.pt"
