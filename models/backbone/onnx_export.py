"""The backbone as an ONNX graph for ONNX Runtime: export, constant folding, pad folding.

EfficientNet-Lite0's weights come from TensorFlow, whose "SAME" padding of a strided
convolution is asymmetric (the extra pixel on the right/bottom). PyTorch's ``Conv2d`` only
pads symmetrically, so the model pads explicitly (``SamePadConv2d``) and the exported graph
has a ``Pad`` in front of each of those five convolutions. ONNX ``Conv`` itself takes
asymmetric ``pads``; left in the graph, each ``Pad`` breaks ONNX Runtime's blocked (NCHWc)
layout, which then reorders the tensor before and after it: at 224×224 on 2 cores that
took the backbone from 4.4 to 7.0 ms. :func:`fold_pads_into_convs` moves each such pad into
its convolution's ``pads`` attribute, which computes exactly the same thing.

The rewrite works on a constant-folded copy of the graph (ONNX Runtime's *basic* level:
hardware-independent rewrites only, so the result is portable ONNX), where the pad
amounts are initializers rather than the shape arithmetic the exporter writes.
"""

from __future__ import annotations

import io
import logging
import os
import tempfile
import warnings

import numpy as np
import torch

log = logging.getLogger(__name__)

ONNX_OPSET = 17
# Bumped whenever the graph written for the same weights changes (cache file names).
GRAPH_VERSION = 2


def export_onnx(module: torch.nn.Module, input_size: int) -> bytes:
    """``module`` (N, 3, S, S) → (N, D) as optimised ONNX bytes: dynamic batch, fixed S."""
    module = module.eval()
    x = torch.zeros(1, 3, input_size, input_size)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            (x,),
            buf,  # type: ignore[arg-type]
            input_names=["input"],
            output_names=["features"],
            dynamic_axes={"input": {0: "batch"}, "features": {0: "batch"}},
            opset_version=ONNX_OPSET,
            dynamo=False,
        )
    raw = buf.getvalue()
    try:
        folded = constant_fold(raw)
    except OSError as e:  # no writable temporary folder: the unfolded graph is correct, slower
        log.warning("cannot constant-fold the ONNX graph (%s); using it unfolded", e)
        return raw
    return fold_pads_into_convs(folded)


def constant_fold(model: bytes) -> bytes:
    """``model`` after ONNX Runtime's basic, hardware-independent rewrites (constant folding)."""
    import onnxruntime as ort

    fd, path = tempfile.mkstemp(suffix=".onnx")
    os.close(fd)
    try:
        so = ort.SessionOptions()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
        so.optimized_model_filepath = path
        so.log_severity_level = 3
        ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def fold_pads_into_convs(model: bytes) -> bytes:
    """Merge every zero-valued constant ``Pad`` whose only consumer is a ``Conv`` into it.

    A pad is folded only when its amounts are an initializer, it pads the two spatial
    axes only (never batch or channels), by non-negative amounts, with the constant 0, and
    nothing else reads its output. Every other node is left as it was.
    """
    import onnx
    from onnx import helper, numpy_helper

    graph_model = onnx.load_from_string(model)
    graph = graph_model.graph
    inits = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    outputs = {o.name for o in graph.output}

    folded: list[onnx.NodeProto] = []
    for pad in [n for n in graph.node if n.op_type == "Pad"]:
        amounts = inits.get(pad.input[1]) if len(pad.input) > 1 else None
        mode = next((a.s for a in pad.attribute if a.name == "mode"), b"constant")
        value = inits.get(pad.input[2]) if len(pad.input) > 2 and pad.input[2] else None
        users = consumers.get(pad.output[0], [])
        if (
            amounts is None
            or amounts.shape != (8,)
            or mode != b"constant"
            or (value is not None and np.any(value != 0))
            or (len(pad.input) > 3 and pad.input[3])  # an axes input: not produced here
            or len(users) != 1
            or users[0].op_type != "Conv"
            or users[0].input[0] != pad.output[0]
            or pad.output[0] in outputs
        ):
            continue
        n_b, c_b, h_b, w_b, n_e, c_e, h_e, w_e = (int(a) for a in amounts)
        if n_b or c_b or n_e or c_e or min(h_b, w_b, h_e, w_e) < 0:
            continue
        conv = users[0]
        old = next((a for a in conv.attribute if a.name == "pads"), None)
        base = list(old.ints) if old is not None else [0, 0, 0, 0]
        auto_pad = next((a.s for a in conv.attribute if a.name == "auto_pad"), b"NOTSET")
        if auto_pad != b"NOTSET":
            continue
        new = [base[0] + h_b, base[1] + w_b, base[2] + h_e, base[3] + w_e]
        if old is not None:
            conv.attribute.remove(old)
        conv.attribute.append(helper.make_attribute("pads", new))
        conv.input[0] = pad.input[0]
        folded.append(pad)

    for pad in folded:
        graph.node.remove(pad)
    used = {name for node in graph.node for name in node.input}
    for init in [t for t in graph.initializer if t.name not in used]:
        graph.initializer.remove(init)
    onnx.checker.check_model(graph_model)
    return graph_model.SerializeToString()
