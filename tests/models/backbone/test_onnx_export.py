"""The exported backbone graph: TensorFlow "SAME" pads folded into the convolutions."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from torch import nn

from models.backbone.efficientnet_lite import SamePadConv2d
from models.backbone.onnx_export import export_onnx, fold_pads_into_convs


class _Pooled(nn.Module):
    def __init__(self, body: nn.Module) -> None:
        super().__init__()
        self.body = body

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).mean(dim=(2, 3))


class _Reflect(nn.Module):
    """A reflect pad before a conv: not a zero pad, so it must stay a Pad node."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(nn.functional.pad(x, [1, 1, 1, 1], mode="reflect"))


class _Shared(nn.Module):
    """One zero pad read by two convs: folding it into one would change the other."""

    def __init__(self) -> None:
        super().__init__()
        self.a = nn.Conv2d(3, 4, 3, stride=2)
        self.b = nn.Conv2d(3, 4, 3, stride=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = nn.functional.pad(x, [0, 1, 0, 1])
        return self.a(p) + self.b(p)


def _same_pad_net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(
        SamePadConv2d(3, 8, 3, 2),
        nn.BatchNorm2d(8),
        nn.ReLU6(),
        SamePadConv2d(8, 8, 5, 2, groups=8),
        nn.Conv2d(8, 16, 1),
    ).eval()


def _run(model: bytes, x: np.ndarray) -> np.ndarray:
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    return sess.run(None, {sess.get_inputs()[0].name: x})[0]


def _ops(model: bytes) -> list[str]:
    return [n.op_type for n in onnx.load_from_string(model).graph.node]


@pytest.mark.parametrize("size", [32, 33])
def test_same_pads_become_asymmetric_conv_pads(size):
    net = _Pooled(_same_pad_net())
    model = export_onnx(net, size)
    assert "Pad" not in _ops(model)
    pads = [
        list(a.ints)
        for n in onnx.load_from_string(model).graph.node
        if n.op_type == "Conv"
        for a in n.attribute
        if a.name == "pads"
    ]
    if size % 2 == 0:  # even input: TensorFlow puts the extra pixel right/bottom
        assert [0, 0, 1, 1] in pads and [1, 1, 2, 2] in pads
    x = np.random.default_rng(0).random((2, 3, size, size), dtype=np.float32)
    with torch.no_grad():
        want = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(_run(model, x), want, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("module", [_Reflect, _Shared])
def test_pads_that_cannot_be_folded_stay(module):
    torch.manual_seed(0)
    net = _Pooled(module()).eval()
    model = export_onnx(net, 16)
    assert "Pad" in _ops(model)
    x = np.random.default_rng(1).random((1, 3, 16, 16), dtype=np.float32)
    with torch.no_grad():
        want = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(_run(model, x), want, atol=1e-5, rtol=1e-4)


def test_a_graph_without_pads_is_unchanged_in_behaviour():
    torch.manual_seed(0)
    net = _Pooled(nn.Conv2d(3, 4, 3, padding=1)).eval()
    model = export_onnx(net, 8)
    again = fold_pads_into_convs(model)
    assert _ops(again) == _ops(model)


def test_without_a_temporary_folder_the_unfolded_graph_is_used(monkeypatch, caplog):
    import tempfile

    def no_tmp(*args, **kwargs):
        raise OSError("no temporary folder")

    monkeypatch.setattr(tempfile, "mkstemp", no_tmp)
    net = _Pooled(_same_pad_net())
    model = export_onnx(net, 32)
    assert "Pad" in _ops(model) and "unfolded" in caplog.text
    x = np.random.default_rng(2).random((1, 3, 32, 32), dtype=np.float32)
    with torch.no_grad():
        want = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(_run(model, x), want, atol=1e-5, rtol=1e-4)
