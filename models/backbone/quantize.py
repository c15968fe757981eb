"""An int8 backbone: ONNX Runtime static quantization of the fp32 graph.

EfficientNet-Lite0 was designed to quantize well (ReLU6, no squeeze-excite). The int8
graph is the fp32 graph of :mod:`models.backbone.onnx_export` run through ONNX Runtime's
static quantization:

- **format** QDQ (QuantizeLinear/DequantizeLinear pairs around each quantized op, which
  ONNX Runtime fuses into integer kernels), **weights** int8 per output channel,
  **activations** uint8 per tensor (U8S8: the fast integer path on x86 with AVX2 or
  AVX-512), ranges by min/max over the calibration frames;
- the **first convolution stays float**: it sees the raw normalised pixels; keeping it
  float raised the mean cosine similarity to the fp32 features over the calibration frames
  from 0.977 to 0.982 at no measurable cost in time (docs/backbone.md);
- **calibration frames** are forearm-camera renders of human-like reaches on the four
  training backgrounds (:func:`calibration_frames`), fixed by ``CALIBRATION_SEED``: the
  same graph on every machine for the same weights, size and onnxruntime version.

The graph is cached beside the fp32 one (``models.backbone.extractor.cache_dir``) under a
name that carries ``CALIBRATION_VERSION``; bump it whenever the recipe changes.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

#: Bumped whenever the quantization recipe or its calibration frames change (cache names).
CALIBRATION_VERSION = 1
CALIBRATION_SEED = 0
#: Calibration set: this many reaches, each seen at ``FRAMES_PER_REACH`` evenly spaced times.
CALIBRATION_REACHES = 16
FRAMES_PER_REACH = 8


def calibration_frames(
    size: int, *, reaches: int = CALIBRATION_REACHES, seed: int = CALIBRATION_SEED
) -> np.ndarray:
    """uint8 (reaches × FRAMES_PER_REACH, size, size, 3) renders of human-like reaches
    from the three seats to random slots, cycling through the training backgrounds and the
    target orders (the held-out background bg4 is never used)."""
    from sim import scene as S
    from sim.trajectories import human_trial
    from sim.world import World

    rng = np.random.default_rng([seed, 8])
    perms = S.permutations()
    frames: list[np.ndarray] = []
    world = World(S.TRAIN_BACKGROUNDS[0], width=size, height=size)
    try:
        for k in range(reaches):
            world.configure(
                S.TRAIN_BACKGROUNDS[k % len(S.TRAIN_BACKGROUNDS)],
                perms[int(rng.integers(len(perms)))],
                False,
            )
            trial = human_trial(
                int(rng.integers(S.N_SLOTS)), rng, seat=int(rng.integers(3)), fps=30.0
            )
            for i in np.linspace(0, len(trial.position) - 1, FRAMES_PER_REACH).astype(int):
                world.set_forearm_pose(trial.position[i], trial.forward[i])
                frames.append(world.render().copy())
    finally:
        world.close()
    return np.stack(frames)


class _Frames:
    """ONNX Runtime's calibration reader: one preprocessed frame per call."""

    def __init__(self, input_name: str, x: np.ndarray) -> None:
        self._items = iter([{input_name: x[i : i + 1]} for i in range(len(x))])

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._items, None)


def quantize_int8(fp32_graph: bytes, calibration: np.ndarray) -> bytes:
    """The int8 (QDQ) graph of ``fp32_graph``, with activation ranges from ``calibration``
    (float32 (N, 3, S, S) network inputs, i.e. preprocessed frames)."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    model = onnx.load_from_string(fp32_graph)
    input_name = model.graph.input[0].name
    convs = [n.name for n in model.graph.node if n.op_type == "Conv"]
    if not convs:
        raise ValueError("the graph has no convolution to quantize")

    class Reader(_Frames, CalibrationDataReader):
        pass

    with tempfile.TemporaryDirectory(prefix="grasp-int8-") as tmp:
        src, pre, out = (os.path.join(tmp, n) for n in ("fp32.onnx", "pre.onnx", "int8.onnx"))
        Path(src).write_bytes(fp32_graph)
        quant_pre_process(src, pre, skip_symbolic_shape=True)
        quantize_static(
            pre,
            out,
            Reader(input_name, np.ascontiguousarray(calibration, dtype=np.float32)),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=[convs[0]],
        )
        return Path(out).read_bytes()


def build_int8_graph(fp32_graph: bytes, preprocess: Any, input_size: int) -> bytes:
    """Render the calibration frames, preprocess them as the backbone does, quantize."""
    t0 = time.perf_counter()
    x = preprocess(calibration_frames(input_size))
    data = quantize_int8(fp32_graph, x)
    log.info(
        "quantized the backbone to int8 on %d calibration frames in %.1f s",
        len(x),
        time.perf_counter() - t0,
    )
    return data
