"""Recognition heads on top of the backbone features (paper Section IV-A).

* **BMLP** — FC 128 ReLU → FC 128 ReLU → softmax layer over the K targets plus a one-unit
  layer for log σ² (the aleatoric / data uncertainty).
* **BGRU** — FC 128 ReLU → one *variational* GRU layer (128) → the same two output layers.
* **MLP** / **GRU** — the same shapes without the log σ² unit; dropout only while training,
  one deterministic pass at inference, confidence = max softmax.

Dropout (p = 0.1) follows the Keras ``Dense → Dropout`` pattern: it acts on the output of
every hidden layer, i.e. on the input of every subsequent weight layer. The backbone features
themselves are not dropped, so the first layer is computed once per frame and only the layers
after it run T times during Monte-Carlo inference.

Dropout is expressed through explicit **masks** (values 0 or 1/(1-p)) so the same module is
used for training (masks drawn per row), for MC-dropout inference (one mask row per sample)
and for variational recurrent dropout (one mask per sequence, fixed across time, Gal &
Ghahramani 2016). Masks broadcast against the activations: an activation of shape (1, H)
times masks of shape (T, H) gives the T samples of one frame.

Mask layout (``HeadSpec.mask_widths``):

* MLP kinds: ``[after fc1, after fc2]``
* GRU kinds: ``[GRU input (= after fc1), GRU recurrent state, GRU output]``
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from models.catalog import BAYESIAN_KINDS, HEAD_KINDS


@dataclass(frozen=True, slots=True)
class HeadSpec:
    """Shape of a head. ``in_dim`` counts backbone features plus any extra inputs."""

    kind: str
    in_dim: int
    num_classes: int
    hidden: int = 128
    dropout: float = 0.1

    def __post_init__(self) -> None:
        if self.kind not in HEAD_KINDS:
            raise ValueError(f"unknown head kind {self.kind!r}; choose one of {HEAD_KINDS}")
        if self.in_dim < 1 or self.num_classes < 2 or self.hidden < 1:
            raise ValueError(
                f"bad head shape: in_dim={self.in_dim}, num_classes={self.num_classes}, "
                f"hidden={self.hidden} (need in_dim ≥ 1, num_classes ≥ 2, hidden ≥ 1)"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1); got {self.dropout}")

    @property
    def bayesian(self) -> bool:
        """MC-dropout sampling at inference and a log σ² output."""
        return self.kind in BAYESIAN_KINDS

    @property
    def recurrent(self) -> bool:
        return self.kind in ("bgru", "gru")

    @property
    def mask_widths(self) -> tuple[int, ...]:
        n = 3 if self.recurrent else 2
        return (self.hidden,) * n

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HeadSpec:
        return cls(
            kind=str(d["kind"]),
            in_dim=int(d["in_dim"]),
            num_classes=int(d["num_classes"]),
            hidden=int(d.get("hidden", 128)),
            dropout=float(d.get("dropout", 0.1)),
        )


def sample_masks(
    spec: HeadSpec, rows: int, *, generator: torch.Generator | None = None
) -> list[Tensor]:
    """Draw one dropout mask per row for every masked layer (values 0 or 1/(1-p))."""
    keep = 1.0 - spec.dropout
    out = []
    for w in spec.mask_widths:
        u = torch.rand((rows, w), generator=generator)
        out.append((u >= spec.dropout).to(torch.float32) / keep)
    return out


class Head(nn.Module):
    """Common parts: input standardisation and the two output layers."""

    def __init__(self, spec: HeadSpec) -> None:
        super().__init__()
        self.spec = spec
        self.register_buffer("input_mean", torch.zeros(spec.in_dim))
        self.register_buffer("input_std", torch.ones(spec.in_dim))
        self.fc1 = nn.Linear(spec.in_dim, spec.hidden)
        self.cls = nn.Linear(spec.hidden, spec.num_classes)
        self.logvar = nn.Linear(spec.hidden, 1) if spec.bayesian else None

    input_mean: Tensor
    input_std: Tensor

    def set_input_stats(self, mean: Tensor, std: Tensor) -> None:
        """Standardise inputs with the training set's per-dimension mean and std."""
        std = torch.where(std > 1e-6, std, torch.ones_like(std))
        self.input_mean.copy_(mean.to(torch.float32))
        self.input_std.copy_(std.to(torch.float32))

    def _standardise(self, x: Tensor) -> Tensor:
        return (x - self.input_mean) / self.input_std

    def _outputs(self, h: Tensor) -> tuple[Tensor, Tensor | None]:
        logits = self.cls(h)
        logvar = self.logvar(h).squeeze(-1) if self.logvar is not None else None
        return logits, logvar

    def _train_masks(self, rows: int, device: torch.device) -> list[Tensor] | None:
        if not self.training or self.spec.dropout == 0.0:
            return None
        return [m.to(device) for m in sample_masks(self.spec, rows)]


class MLPHead(Head):
    """BMLP / MLP: FC-ReLU, FC-ReLU, softmax layer (+ log σ² unit)."""

    def __init__(self, spec: HeadSpec) -> None:
        if spec.recurrent:
            raise ValueError(f"MLPHead cannot build a {spec.kind!r} head")
        super().__init__(spec)
        self.fc2 = nn.Linear(spec.hidden, spec.hidden)

    def forward(self, x: Tensor, masks: list[Tensor] | None = None) -> tuple[Tensor, Tensor | None]:
        """``x`` (..., in_dim) → logits (..., C) and log σ² (...) (None for baselines).

        ``masks``: ``[m1, m2]`` broadcastable to the hidden activations. Without masks the
        module draws fresh ones per row while training and uses none in eval mode.
        """
        if masks is None:
            rows = int(x.reshape(-1, x.shape[-1]).shape[0])
            drawn = self._train_masks(rows, x.device)
            if drawn is not None:
                lead = x.shape[:-1]
                masks = [m.reshape(*lead, m.shape[-1]) for m in drawn]
        h = torch.relu(self.fc1(self._standardise(x)))
        if masks is not None:
            h = h * masks[0]
        h = torch.relu(self.fc2(h))
        if masks is not None:
            h = h * masks[1]
        return self._outputs(h)


class VariationalGRUCell(nn.Module):
    """A GRU cell with the exact math and parameter names of ``torch.nn.GRUCell``
    (gates r, z, n stacked in that order), plus an optional recurrent dropout mask applied
    to the state where it enters the recurrent weights:

        r = σ(W_ir x + b_ir + W_hr (h⊙m) + b_hr)
        z = σ(W_iz x + b_iz + W_hz (h⊙m) + b_hz)
        n = tanh(W_in x + b_in + r ⊙ (W_hn (h⊙m) + b_hn))
        h' = (1 − z) ⊙ n + z ⊙ h
    """

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.weight_ih = nn.Parameter(torch.empty(3 * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(3 * hidden_size, hidden_size))
        self.bias_ih = nn.Parameter(torch.empty(3 * hidden_size))
        self.bias_hh = nn.Parameter(torch.empty(3 * hidden_size))
        bound = 1.0 / hidden_size**0.5
        for p in self.parameters():
            nn.init.uniform_(p, -bound, bound)

    def input_gates(self, x: Tensor) -> Tensor:
        """The input part of all three gates, W_i· x + b_i·, (..., 3H); can run for a
        whole sequence at once."""
        return torch.nn.functional.linear(x, self.weight_ih, self.bias_ih)

    def step(self, gi: Tensor, h: Tensor, rec_mask: Tensor | None = None) -> Tensor:
        """One time step from precomputed input gates ``gi`` (B, 3H) and state ``h`` (B, H)."""
        hm = h * rec_mask if rec_mask is not None else h
        gh = torch.nn.functional.linear(hm, self.weight_hh, self.bias_hh)
        H = self.hidden_size
        r = torch.sigmoid(gi[..., :H] + gh[..., :H])
        z = torch.sigmoid(gi[..., H : 2 * H] + gh[..., H : 2 * H])
        n = torch.tanh(gi[..., 2 * H :] + r * gh[..., 2 * H :])
        return (1.0 - z) * n + z * h

    def forward(self, x: Tensor, h: Tensor, rec_mask: Tensor | None = None) -> Tensor:
        return self.step(self.input_gates(x), h, rec_mask)


class GRUHead(Head):
    """BGRU / GRU: FC-ReLU → variational GRU → softmax layer (+ log σ² unit)."""

    def __init__(self, spec: HeadSpec) -> None:
        if not spec.recurrent:
            raise ValueError(f"GRUHead cannot build a {spec.kind!r} head")
        super().__init__(spec)
        self.gru = VariationalGRUCell(spec.hidden, spec.hidden)

    def init_state(self, rows: int) -> Tensor:
        return torch.zeros(rows, self.spec.hidden)

    def forward(
        self,
        x: Tensor,
        masks: list[Tensor] | None = None,
        h0: Tensor | None = None,
    ) -> tuple[Tensor, Tensor | None, Tensor]:
        """Run whole sequences.

        ``x`` (B, L, in_dim) (B may be 1 and broadcast against B' mask rows). ``masks``:
        ``[m_in, m_rec, m_out]`` each (B', H), one per sequence, fixed over all L steps.
        Without masks they are drawn per sequence while training, none in eval mode.
        Returns logits (B', L, C), log σ² (B', L) or None, and the last state (B', H).
        """
        if x.ndim != 3:
            raise ValueError(f"GRUHead expects (batch, time, features); got shape {x.shape}")
        if masks is None:
            masks = self._train_masks(int(x.shape[0]), x.device)
        u = torch.relu(self.fc1(self._standardise(x)))  # (B, L, H)
        if masks is not None:
            u = u * masks[0][:, None, :]
        gi = self.gru.input_gates(u)  # (B', L, 3H)
        rows = int(gi.shape[0])
        h = h0 if h0 is not None else self.init_state(rows).to(x.device)
        rec = masks[1] if masks is not None else None
        states = []
        for t in range(int(gi.shape[1])):
            h = self.gru.step(gi[:, t], h, rec)
            states.append(h)
        o = torch.stack(states, dim=1)
        if masks is not None:
            o = o * masks[2][:, None, :]
        logits, logvar = self._outputs(o)
        return logits, logvar, h


def build_head(spec: HeadSpec) -> MLPHead | GRUHead:
    return GRUHead(spec) if spec.recurrent else MLPHead(spec)
