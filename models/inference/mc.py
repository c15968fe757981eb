"""Monte-Carlo dropout inference, batched over the T samples (paper eq. (7)–(9)).

Two implementations of the same computation:

* :func:`reference_samples` — the PyTorch head modules of :mod:`models.inference.heads` called with
  explicit masks (the training code path).
* :class:`FastHead` / :class:`MCSampler` — a NumPy float32 copy of the weights with
  preallocated buffers for streaming. No Python loop over T: the frame's first-layer
  activation is computed once, broadcast against T mask rows, and every later layer is one
  matrix product over all T rows (the softmax and log σ² layers are fused into one product).
  Agrees with the reference path to ``FAST_PATH_ATOL`` + ``FAST_PATH_RTOL``·|x| (float32
  rounding; tested).

Dropout masks are drawn from a NumPy ``Generator`` seeded with ``(seed, trial index)`` at the
start of each trial. ``Generator.random`` yields the same stream whether it is asked for one
frame's (T, W) block at a time or for a trial's (L, T, W) block at once, so streaming and
offline batch evaluation see identical masks.

* BMLP: fresh masks every frame.
* BGRU: one mask set per sample drawn at the start of the trial and kept for all its frames
  (variational dropout); T hidden states, one per sample.
* MLP / GRU baselines: a single deterministic pass (T = 1, no masks).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import logging
import threading
from collections.abc import Callable, Iterator

import numpy as np
import torch

from models.inference.heads import GRUHead, Head, HeadSpec, MLPHead
from models.inference.uncertainty import softmax

log = logging.getLogger(__name__)

# |fast − reference| ≤ FAST_PATH_ATOL + FAST_PATH_RTOL·|reference| on probabilities, logits,
# log σ² and the measures made from them, with float32 weights (tested in tests/models). The
# relative part matters for the data uncertainty, a sum of σ² that reaches hundreds on an
# untrained head: there float32 rounding alone is ~1e-6 relative, whatever the CPU's SIMD width.
FAST_PATH_ATOL = 1e-4
FAST_PATH_RTOL = 1e-5


@functools.cache
def _openblas_threads() -> tuple[Callable[[], int], Callable[[int], None]] | None:
    """Getter/setter of the thread count of the OpenBLAS that NumPy loaded, if any."""
    try:
        with open("/proc/self/maps") as f:
            libs = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln})
    except OSError:
        return None
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas", "openblas"):
            for suffix in ("64_", ""):
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype = ctypes.c_int
                    put.argtypes = [ctypes.c_int]
                    return (lambda g=get: int(g())), (lambda n, p=put: p(int(n)))
    return None


_blas_lock = threading.Lock()


@contextlib.contextmanager
def single_thread_blas() -> Iterator[None]:
    """Run the enclosed NumPy matrix products on one BLAS thread.

    The per-frame products are small ((T, 128) × (128, 384)); OpenBLAS splits them across
    threads, and on a busy 2-core machine waking those threads cost 1–100 ms per frame
    (measured: BMLP head p50 16.5 ms with threads, 0.27 ms on one). Restores the previous
    count afterwards; a no-op when NumPy's BLAS is not OpenBLAS.
    """
    ctl = _openblas_threads()
    if ctl is None:
        yield
        return
    get, put = ctl
    with _blas_lock:
        before = get()
        if before != 1:
            put(1)
        try:
            yield
        finally:
            if before != 1:
                put(before)


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the enclosed PyTorch ops on ``n`` intra-op threads (None: leave as is).

    Training the heads and the calibrator multiplies small matrices; on a busy 2-core
    machine two threads made the recurrent training tests ~40× slower than one.
    """
    if n is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = 0.5 * (1.0 + np.tanh(0.5 * x))
    return out


def draw_masks(rng: np.random.Generator, spec: HeadSpec, lead: tuple[int, ...]) -> list[np.ndarray]:
    """Masks of shape (*lead, H) for each masked layer; values 0 or 1/(1-p), float32.

    One uniform block (*lead, Σ widths) is drawn and split, so drawing (L, T) at once gives
    the same masks as L draws of (T,).
    """
    widths = spec.mask_widths
    u = rng.random((*lead, sum(widths)))
    return _split_masks(u, spec)


def _split_masks(u: np.ndarray, spec: HeadSpec) -> list[np.ndarray]:
    scale = np.float32(1.0 / (1.0 - spec.dropout))
    keep = (u >= spec.dropout).astype(np.float32) * scale
    out, start = [], 0
    for w in spec.mask_widths:
        out.append(keep[..., start : start + w])
        start += w
    return out


class FastHead:
    """NumPy float32 copy of a head's weights with the MC forward passes."""

    def __init__(self, head: Head) -> None:
        self.spec = head.spec
        sd = {k: v.detach().cpu().to(torch.float32).numpy() for k, v in head.state_dict().items()}
        self.mean = sd["input_mean"].copy()
        self.inv_std = (1.0 / sd["input_std"]).astype(np.float32)
        self.w1 = np.ascontiguousarray(sd["fc1.weight"].T)
        self.b1 = sd["fc1.bias"].copy()
        out_w = [sd["cls.weight"]]
        out_b = [sd["cls.bias"]]
        if self.spec.bayesian:
            out_w.append(sd["logvar.weight"])
            out_b.append(sd["logvar.bias"])
        self.w_out = np.ascontiguousarray(np.concatenate(out_w, axis=0).T)  # (H, C[+1])
        self.b_out = np.concatenate(out_b).astype(np.float32)
        if self.spec.recurrent:
            self.w_ih = np.ascontiguousarray(sd["gru.weight_ih"].T)  # (H, 3H)
            self.b_ih = sd["gru.bias_ih"].copy()
            self.w_hh = np.ascontiguousarray(sd["gru.weight_hh"].T)
            self.b_hh = sd["gru.bias_hh"].copy()
        else:
            self.w2 = np.ascontiguousarray(sd["fc2.weight"].T)
            self.b2 = sd["fc2.bias"].copy()

    def first_layer(self, x: np.ndarray) -> np.ndarray:
        """ReLU(fc1(standardised x)) for x (..., in_dim) → (..., H)."""
        x = np.asarray(x, dtype=np.float32)
        z = ((x - self.mean) * self.inv_std) @ self.w1 + self.b1
        out: np.ndarray = np.maximum(z, 0.0, out=z)
        return out

    def _split_out(self, out: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        C = self.spec.num_classes
        if self.spec.bayesian:
            return out[..., :C], out[..., C]
        return out, None

    def mlp(
        self, x: np.ndarray, masks: list[np.ndarray] | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """MLP kinds: x (N, in_dim), masks [(N, T, H), (N, T, H)] or None (T = 1).

        Returns logits (N, T, C) and log σ² (N, T) (None for the baseline)."""
        H = self.spec.hidden
        u = self.first_layer(x)  # (N, H)
        n = u.shape[0]
        if masks is None:
            h = u
            t = 1
        else:
            t = masks[0].shape[1]
            h = (u[:, None, :] * masks[0]).reshape(n * t, H)
        h2 = h @ self.w2
        h2 += self.b2
        np.maximum(h2, 0.0, out=h2)
        if masks is not None:
            h2 *= masks[1].reshape(n * t, H)
        out = h2 @ self.w_out
        out += self.b_out
        return self._split_out(out.reshape(n, t, -1))

    def gru_step(
        self,
        u: np.ndarray,
        h: np.ndarray,
        masks: list[np.ndarray] | None,
        gi: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One GRU step for R rows. ``u`` first-layer activation (H,) or (R, H); ``h``
        state (R, H); ``masks`` [m_in, m_rec, m_out] each (R, H) or None. ``gi`` may hold
        the precomputed input gates (R, 3H). Returns the new state and the output layer's
        raw values (R, C[+1])."""
        H = self.spec.hidden
        if gi is None:
            ui = u * masks[0] if masks is not None else np.atleast_2d(u)
            gi = ui @ self.w_ih
            gi += self.b_ih
        hm = h * masks[1] if masks is not None else h
        gh = hm @ self.w_hh
        gh += self.b_hh
        r = _sigmoid(gi[:, :H] + gh[:, :H])
        z = _sigmoid(gi[:, H : 2 * H] + gh[:, H : 2 * H])
        n = np.tanh(gi[:, 2 * H :] + r * gh[:, 2 * H :])
        h_new = (1.0 - z) * n + z * h
        o = h_new * masks[2] if masks is not None else h_new
        out = o @ self.w_out
        out += self.b_out
        return h_new, out


class MCSampler:
    """Streaming T-sample head for one recognizer: owns the RNG, masks and states.

    ``start_trial(i)`` seeds the masks with ``(seed, i)``; ``step(x)`` returns the per-sample
    probabilities (T, C) and log σ² (T,) of one frame; ``run_trial(xs)`` does a whole
    trial at once and equals stepping through it (to ``FAST_PATH_ATOL`` + ``FAST_PATH_RTOL``·|x|).
    """

    def __init__(self, head: Head, *, T: int = 100, seed: int = 0) -> None:
        if T < 1:
            raise ValueError(f"T must be ≥ 1; got {T}")
        if seed < 0:
            raise ValueError(f"seed must be ≥ 0; got {seed}")
        if head.spec.bayesian and head.spec.dropout == 0.0:
            raise ValueError(
                f"a {head.spec.kind} head with dropout 0 gives T identical samples; "
                "MC-dropout needs dropout > 0"
            )
        self.fast = FastHead(head)
        self.spec = head.spec
        self.T = T if self.spec.bayesian else 1
        self.seed = int(seed)
        H = self.spec.hidden
        self._u = np.empty((self.T, sum(self.spec.mask_widths)), dtype=np.float64)
        self._rng = np.random.default_rng([self.seed, 0])
        self._masks: list[np.ndarray] | None = None
        self._h = np.zeros((self.T, H), dtype=np.float32)
        self.start_trial(0)

    def start_trial(self, index: int) -> None:
        self._rng = np.random.default_rng([self.seed, int(index)])
        self._h = np.zeros((self.T, self.spec.hidden), dtype=np.float32)
        self._masks = None
        if self.spec.bayesian and self.spec.recurrent:
            self._masks = draw_masks(self._rng, self.spec, (self.T,))

    @property
    def masks(self) -> list[np.ndarray] | None:
        """The BGRU's masks for the current trial (None for other kinds)."""
        return self._masks

    def _frame_masks(self) -> list[np.ndarray]:
        self._rng.random(out=self._u)
        return [m[None] for m in _split_masks(self._u, self.spec)]

    def step(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """One frame's features (in_dim,) → sample probabilities (T, C), log σ² (T,)."""
        x = np.asarray(x, dtype=np.float32).reshape(1, -1)
        with single_thread_blas():
            return self._step(x)

    def _step(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        if self.spec.recurrent:
            u = self.fast.first_layer(x)[0]
            self._h, out = self.fast.gru_step(u, self._h, self._masks)
            logits, logvar = self.fast._split_out(out)
        else:
            masks = self._frame_masks() if self.spec.bayesian else None
            lg, lv = self.fast.mlp(x, masks)
            logits, logvar = lg[0], (lv[0] if lv is not None else None)
        return softmax(logits.astype(np.float64)), logvar

    def run_trial(self, xs: np.ndarray, index: int) -> tuple[np.ndarray, np.ndarray | None]:
        """A whole trial's features (L, in_dim) → (L, T, C) probabilities, (L, T) log σ².

        Starts trial ``index`` (as :meth:`start_trial`) and leaves the sampler at its end.
        """
        self.start_trial(index)
        xs = np.asarray(xs, dtype=np.float32).reshape(len(xs), -1)
        with single_thread_blas():
            return self._run_trial(xs)

    def _run_trial(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        L = xs.shape[0]
        if not self.spec.recurrent:
            masks = draw_masks(self._rng, self.spec, (L, self.T)) if self.spec.bayesian else None
            logits, logvar = self.fast.mlp(xs, masks)
            return softmax(logits.astype(np.float64)), logvar
        u = self.fast.first_layer(xs)  # (L, H)
        H = self.spec.hidden
        m = self._masks
        ui = u[:, None, :] * m[0][None] if m is not None else u[:, None, :]
        gi_all = ui.reshape(-1, H) @ self.fast.w_ih
        gi_all += self.fast.b_ih
        gi_all = gi_all.reshape(L, self.T, 3 * H)
        outs = []
        for t in range(L):
            self._h, out = self.fast.gru_step(u[t], self._h, m, gi=gi_all[t])
            outs.append(out)
        logits, logvar = self.fast._split_out(np.stack(outs))
        return softmax(logits.astype(np.float64)), logvar


def reference_samples(
    head: Head, xs: np.ndarray, masks: list[np.ndarray] | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The PyTorch path: logits (L, T, C) and log σ² (L, T) for a trial's features (L, D).

    ``masks``: MLP kinds (L, T, H) per layer (fresh per frame); GRU kinds (T, H) per layer
    (fixed for the trial); None for one deterministic pass (T = 1).
    """
    x = torch.as_tensor(np.asarray(xs, dtype=np.float32))
    tm = [torch.as_tensor(m) for m in masks] if masks is not None else None
    was_training = head.training
    head.eval()
    try:
        with torch.no_grad():
            if isinstance(head, GRUHead):
                logits, logvar, _ = head(x[None], tm)  # (T, L, C)
                lg = logits.transpose(0, 1).numpy()
                lv = logvar.transpose(0, 1).numpy() if logvar is not None else None
            elif isinstance(head, MLPHead):
                lg_t, lv_t = head(x[:, None, :], tm)  # (L, T, C)
                lg = lg_t.numpy()
                lv = lv_t.numpy() if lv_t is not None else None
            else:
                raise TypeError(f"unsupported head type {type(head).__name__}")
    finally:
        head.train(was_training)
    return lg, lv
