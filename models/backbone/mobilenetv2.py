"""MobileNetV2 (Sandler et al. 2018) with torchvision-compatible state-dict keys.

The module layout mirrors ``torchvision.models.mobilenet_v2`` exactly, so a state dict
saved by torchvision (``features.0.0.weight``, ``features.1.conv.0.0.weight``, ...,
``features.18.1.running_var``, ``classifier.1.weight``) loads with ``load_state_dict``
and vice versa. torchvision itself is not a dependency (it does not import beside the
CPU torch build this project pins).

Layout (width multiplier 1.0, 224×224 input):

- ``features.0``: Conv 3×3/2 (3→32) + BN + ReLU6 (``features.0.{0,1,2}``)
- ``features.1``: InvertedResidual t=1: ``conv.0`` depthwise ConvBNReLU6,
  ``conv.1`` 1×1 linear conv, ``conv.2`` BN
- ``features.2`` … ``features.17``: InvertedResidual t=6: ``conv.0`` pointwise
  ConvBNReLU6, ``conv.1`` depthwise ConvBNReLU6, ``conv.2`` 1×1 linear conv, ``conv.3`` BN
- ``features.18``: Conv 1×1 (320→1280) + BN + ReLU6
- ``classifier``: Dropout(0.2), Linear(1280, num_classes)

The state dict has 314 entries (52 convolutions, 52 batch norms with 5 entries each,
the classifier's weight and bias) and the network 3,504,872 parameters with 1000 classes.
"""

from __future__ import annotations

from typing import Protocol

import torch
from torch import nn

FEATURE_DIM = 1280

# (expansion t, output channels c, repeats n, first stride s) — Table 2 of the paper.
INVERTED_RESIDUAL_SETTING: tuple[tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)


class ConvBNActivation(nn.Sequential):
    """Conv2d (no bias) → BatchNorm2d → ReLU6; keys ``0.weight``, ``1.*``."""

    def __init__(
        self, in_ch: int, out_ch: int, kernel_size: int = 3, stride: int = 1, groups: int = 1
    ) -> None:
        padding = (kernel_size - 1) // 2
        super().__init__(
            nn.Conv2d(in_ch, out_ch, kernel_size, stride, padding, groups=groups, bias=False),
            nn.BatchNorm2d(out_ch),
            nn.ReLU6(inplace=True),
        )


class InvertedResidual(nn.Module):
    """Expand (1×1) → depthwise (3×3) → project (1×1, linear), residual when shapes match."""

    def __init__(self, in_ch: int, out_ch: int, stride: int, expand_ratio: int) -> None:
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 or 2, got {stride}")
        hidden = round(in_ch * expand_ratio)
        self.use_res_connect = stride == 1 and in_ch == out_ch
        layers: list[nn.Module] = []
        if expand_ratio != 1:
            layers.append(ConvBNActivation(in_ch, hidden, kernel_size=1))
        layers.extend(
            [
                ConvBNActivation(hidden, hidden, stride=stride, groups=hidden),
                nn.Conv2d(hidden, out_ch, 1, 1, 0, bias=False),
                nn.BatchNorm2d(out_ch),
            ]
        )
        self.conv = nn.Sequential(*layers)
        self.out_channels = out_ch

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.use_res_connect:
            return x + self.conv(x)
        out: torch.Tensor = self.conv(x)
        return out


def _make_divisible(v: float, divisor: int = 8) -> int:
    new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
    if new_v < 0.9 * v:
        new_v += divisor
    return new_v


class MobileNetV2(nn.Module):
    """MobileNetV2 image classifier; ``pooled_features`` gives the 1280-d descriptor."""

    def __init__(self, num_classes: int = 1000, dropout: float = 0.2) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        input_channel = 32
        last_channel = FEATURE_DIM
        layers: list[nn.Module] = [ConvBNActivation(3, input_channel, stride=2)]
        for t, c, n, s in INVERTED_RESIDUAL_SETTING:
            output_channel = _make_divisible(c)
            for i in range(n):
                layers.append(
                    InvertedResidual(input_channel, output_channel, s if i == 0 else 1, t)
                )
                input_channel = output_channel
        layers.append(ConvBNActivation(input_channel, last_channel, kernel_size=1))
        self.features = nn.Sequential(*layers)
        self.classifier = nn.Sequential(nn.Dropout(p=dropout), nn.Linear(last_channel, num_classes))
        self.num_classes = num_classes
        self._init_weights()

    def _init_weights(self) -> None:
        # Same initialisation as torchvision.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, 0, 0.01)
                nn.init.zeros_(m.bias)

    def pooled_features(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) float → (N, 1280): the feature map averaged over space."""
        return torch.flatten(nn.functional.adaptive_avg_pool2d(self.features(x), 1), 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.classifier(self.pooled_features(x))
        return out


class FeatureNet(Protocol):
    """A backbone network with a pooled-feature method (MobileNetV2, EfficientNet-Lite0)."""

    def pooled_features(self, x: torch.Tensor) -> torch.Tensor: ...


class PooledFeatures(nn.Module):
    """Wraps a backbone so ``forward`` returns the pooled 1280-d features (for export)."""

    def __init__(self, net: FeatureNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.pooled_features(x)


def mobilenet_v2(num_classes: int = 1000, dropout: float = 0.2) -> MobileNetV2:
    """A randomly initialised MobileNetV2 (width 1.0) with ``num_classes`` outputs."""
    return MobileNetV2(num_classes=num_classes, dropout=dropout)
