"""The int8 backbone: the quantized graph, its cache, its id and what loads on it."""

import logging

import numpy as np
import onnx
import pytest
import torch

from models.backbone import quantize
from models.backbone.extractor import Backbone
from models.backbone.mobilenetv2 import mobilenet_v2
from models.backbone.weights import save_checkpoint

SIZE = 48


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    net = mobilenet_v2(num_classes=4)
    with torch.no_grad():
        net.train()(torch.rand(6, 3, SIZE, SIZE))
    path = tmp_path_factory.mktemp("bb") / "backbone.pt"
    save_checkpoint(path, net.state_dict(), input_size=SIZE, class_names=list("abcd"), half=False)
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One graph cache for the module: the int8 graph is quantized once (seconds)."""
    path = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GRASP_CACHE_DIR", str(path))
        yield path


@pytest.fixture(scope="module")
def int8(ckpt, cache):
    return Backbone.load(ckpt, runtime="onnx-int8", threads=1)


@pytest.fixture(scope="module")
def calib():
    """A few calibration reaches at the test size (renders: the real recipe, smaller)."""
    return quantize.calibration_frames(SIZE, reaches=2)


def _cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))


def test_calibration_frames_are_renders_and_repeatable(calib):
    assert calib.shape == (2 * quantize.FRAMES_PER_REACH, SIZE, SIZE, 3)
    assert calib.dtype == np.uint8 and calib.std() > 5  # real images, not blank
    np.testing.assert_array_equal(calib, quantize.calibration_frames(SIZE, reaches=2))


def test_int8_graph_is_quantized_except_the_first_convolution(int8, cache):
    (graph,) = (cache / "onnx").glob("*-int8c*.onnx")
    model = onnx.load(graph)
    ops = [n.op_type for n in model.graph.node]
    assert ops.count("QuantizeLinear") > 10 and ops.count("DequantizeLinear") > 10
    int8_weights = [
        t for t in model.graph.initializer if t.data_type == onnx.TensorProto.INT8 and t.dims
    ]
    assert len(int8_weights) > 10  # per-channel int8 kernels
    first = next(n for n in model.graph.node if n.op_type == "Conv")
    weight = next(t for t in model.graph.initializer if t.name == first.input[1])
    assert weight.data_type == onnx.TensorProto.FLOAT  # kept float, as the module says


def test_int8_runtime_approximates_fp32_with_its_own_id(ckpt, int8, calib, cache, monkeypatch):
    fp32 = Backbone.load(ckpt, runtime="onnx", threads=1)
    assert int8.runtime == "onnx-int8"
    assert int8.network_id == fp32.network_id == fp32.id
    assert int8.id != fp32.id  # its features get their own cache
    f32, f8 = fp32.features(calib), int8.features(calib)
    assert f8.shape == f32.shape and f8.dtype == np.float32
    assert not np.allclose(f8, f32)  # really another graph
    assert _cosine(f8, f32).mean() > 0.9
    # Cached: a second load does not quantize again.
    assert len(list((cache / "onnx").glob("*-int8c*.onnx"))) == 1

    def boom(*a, **k):
        raise AssertionError("quantized again")

    monkeypatch.setattr(quantize, "build_int8_graph", boom)
    again = Backbone.load(ckpt, runtime="onnx-int8", threads=1)
    np.testing.assert_array_equal(again.features(calib[:3]), f8[:3])


def _run(path, backbone_id: str):
    from models.inference.calibration import Calibrator
    from models.inference.checkpoint import RunConfig, save_calibrator, save_run
    from models.inference.heads import HeadSpec, build_head

    spec = HeadSpec("bmlp", in_dim=1280, num_classes=4, hidden=8)
    cfg = RunConfig(
        head=spec,
        class_names=tuple("abcd"),
        feature_dim=1280,
        backbone_id=backbone_id,
        input_size=SIZE,
    )
    save_run(path, cfg, build_head(spec))
    save_calibrator(path, Calibrator())
    return path


def test_a_head_trained_on_fp32_features_loads_on_the_int8_network(int8, tmp_path, caplog):
    from models.inference.checkpoint import CheckpointError
    from models.inference.recognizer import load_recognizer

    run = _run(tmp_path / "run", int8.network_id)
    with caplog.at_level(logging.WARNING):
        rec = load_recognizer(run, backbone=int8, T=4)
    assert rec.class_names == tuple("abcd")
    assert "onnx-int8" in caplog.text  # said, not silent
    other = _run(tmp_path / "other", "0123456789ab")
    with pytest.raises(CheckpointError, match="trained on features of backbone"):
        load_recognizer(other, backbone=int8, T=4)
