import numpy as np
import pytest
import torch

from core.errors import UserError
from models.backbone.extractor import FEATURE_ATOL, FEATURE_RTOL, Backbone, fuse_conv_bn
from models.backbone.mobilenetv2 import PooledFeatures, mobilenet_v2
from models.backbone.weights import IMAGENET_NORMALIZE, save_checkpoint
from models.catalog import DEFAULT_CHECKPOINT


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A checkpoint with non-trivial BN statistics (so fusion and export are exercised)."""
    torch.manual_seed(0)
    net = mobilenet_v2(num_classes=4)
    with torch.no_grad():
        net.train()(torch.rand(6, 3, 64, 64))
    path = tmp_path_factory.mktemp("bb") / "backbone.pt"
    save_checkpoint(path, net.state_dict(), input_size=64, class_names=list("abcd"), half=False)
    return path


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASP_CACHE_DIR", str(tmp_path / "cache"))


def _frames(n, h=64, w=64, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("runtime", ["onnx", "torch"])
def test_fast_path_matches_pytorch_module(ckpt, runtime):
    bb = Backbone.load(ckpt, runtime=runtime, threads=1)
    assert bb.runtime == runtime
    frames = _frames(3)
    fast = bb.features(frames)
    assert fast.dtype == np.float32 and fast.shape == (3, 1280)
    # Reference: the plain PyTorch module on the documented preprocessing.
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    with torch.no_grad():
        ref = bb.module.pooled_features(x).numpy()
    assert np.abs(ref).max() > 1e-2  # features are not trivially zero
    np.testing.assert_allclose(fast, ref, atol=FEATURE_ATOL, rtol=FEATURE_RTOL)


def test_fused_bn_equals_unfused():
    torch.manual_seed(2)
    net = mobilenet_v2(num_classes=2)
    with torch.no_grad():
        net.train()(torch.rand(4, 3, 48, 48))
    net.eval()
    x = torch.rand(2, 3, 48, 48)
    with torch.no_grad():
        ref = net.pooled_features(x)
    # Load into a fresh module, then fuse: no BatchNorm may remain.
    fresh = PooledFeatures(mobilenet_v2(num_classes=2))
    fresh.net.load_state_dict(net.state_dict())
    fresh = fuse_conv_bn(fresh.eval())
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fresh.modules())
    with torch.no_grad():
        torch.testing.assert_close(fresh(x), ref, atol=1e-5, rtol=1e-4)


def test_preprocess_scaling_layout_and_resize(ckpt):
    bb = Backbone.load(ckpt, runtime="torch", threads=1)
    frame = np.zeros((64, 64, 3), dtype=np.uint8)
    frame[..., 0] = 255
    frame[..., 1] = 51
    x = bb.preprocess(frame)
    assert x.shape == (1, 3, 64, 64) and x.dtype == np.float32 and x.flags.c_contiguous
    np.testing.assert_allclose(x[0, 0], 1.0)
    np.testing.assert_allclose(x[0, 1], 0.2, rtol=1e-6)
    np.testing.assert_allclose(x[0, 2], 0.0)
    big = np.full((2, 120, 90, 3), 200, dtype=np.uint8)
    y = bb.preprocess(big)
    assert y.shape == (2, 3, 64, 64)
    np.testing.assert_allclose(y, 200 / 255, rtol=1e-6)
    small = bb.preprocess(_frames(1, 32, 40))
    assert small.shape == (1, 3, 64, 64)


def test_imagenet_normalisation_applied_when_recorded(tmp_path):
    sd = mobilenet_v2().state_dict()
    p = tmp_path / "imnet.pt"
    save_checkpoint(p, sd, input_size=32, normalize=IMAGENET_NORMALIZE)
    bb = Backbone.load(p, runtime="torch", threads=1)
    frame = np.full((32, 32, 3), 128, dtype=np.uint8)
    x = bb.preprocess(frame)
    mean, std = IMAGENET_NORMALIZE["mean"], IMAGENET_NORMALIZE["std"]
    for c in range(3):
        np.testing.assert_allclose(x[0, c], (128 / 255 - mean[c]) / std[c], rtol=1e-5)


def test_id_depends_on_weights_and_size(ckpt, tmp_path):
    from models.backbone.weights import load_checkpoint

    ck = load_checkpoint(ckpt)
    a = Backbone(ck, runtime="torch")
    assert len(a.id) == 12 and a.input_size == 64 and a.feature_dim == 1280
    assert Backbone.load(ckpt, runtime="torch").id == a.id
    assert Backbone(ck, runtime="torch", input_size=96).id != a.id
    p = tmp_path / "other.pt"
    other = save_checkpoint(p, mobilenet_v2(num_classes=4).state_dict(), input_size=64)
    assert Backbone(other, runtime="torch").id != a.id


def test_onnx_graph_cached_and_reused(ckpt, tmp_path):
    a = Backbone.load(ckpt, runtime="onnx", threads=1)
    cached = list((tmp_path / "cache" / "onnx").glob("*.onnx"))
    assert len(cached) == 1 and a.id in cached[0].name
    mtime = cached[0].stat().st_mtime_ns
    b = Backbone.load(ckpt, runtime="onnx", threads=1)
    assert cached[0].stat().st_mtime_ns == mtime
    f = _frames(2, seed=3)
    np.testing.assert_array_equal(a.features(f), b.features(f))
    cached[0].write_bytes(b"damaged")  # a broken cache entry is replaced, not fatal
    c = Backbone.load(ckpt, runtime="onnx", threads=1)
    np.testing.assert_allclose(c.features(f), a.features(f), atol=FEATURE_ATOL, rtol=FEATURE_RTOL)


def test_timed_features_and_batching(ckpt):
    bb = Backbone.load(ckpt, runtime="onnx", threads=1)
    frames = _frames(70, seed=4)  # more than one chunk
    f, t = bb.timed_features(frames)
    assert f.shape == (70, 1280)
    assert set(t) == {"preprocess", "backbone"} and all(v >= 0 for v in t.values())
    np.testing.assert_allclose(
        bb.features(frames[65:]), f[65:], atol=FEATURE_ATOL, rtol=FEATURE_RTOL
    )


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.zeros((64, 64, 4), np.uint8), "shape"),
        (np.zeros((64, 64), np.uint8), "shape"),
        (np.zeros((64, 64, 3), np.float32), "uint8"),
        (np.zeros((4, 4, 3), np.uint8), "too small"),
    ],
)
def test_bad_frames_rejected(ckpt, bad, match):
    bb = Backbone.load(ckpt, runtime="torch")
    with pytest.raises(UserError, match=match):
        bb.features(bad)


def test_missing_default_says_how_to_create(monkeypatch, tmp_path):
    import models.backbone.extractor as mb

    monkeypatch.setattr(mb, "DEFAULT_CHECKPOINT", tmp_path / "none.pt")
    with pytest.raises(UserError, match="grasp pretrain"):
        Backbone.load(None)
    assert DEFAULT_CHECKPOINT.name == "backbone.pt"


def test_unknown_runtime(ckpt):
    with pytest.raises(UserError, match="runtime"):
        Backbone.load(ckpt, runtime="tensorrt")


def test_bench_recognizer_reports_every_stage(ckpt):
    from models.bench.recognizer import STAGES, bench_recognizer

    res = bench_recognizer(
        size=64, frames=3, warmup=1, model="bmlp", backbone_path=ckpt, T=8, progress=False
    )
    assert set(res["stages"]) == set(STAGES)
    assert all(v["n"] == 3 and v["p95"] >= v["p50"] >= 0 for v in res["stages"].values())
    assert res["targets"]["paper_total_ms"] == 16.4 and res["backbone_id"]
    assert "budget_ms" not in res["targets"]  # the budget is defined at 224 px only
    at224 = bench_recognizer(
        size=224, frames=2, warmup=1, model="bgru", backbone_path=ckpt, T=8, progress=False
    )
    t = at224["targets"]
    assert t["budget_ms"] == 6.5 and t["within_budget"] == (at224["stages"]["total"]["p50"] <= 6.5)


def test_bench_backbone_rows(ckpt):
    from models.bench.recognizer import bench_backbone

    res = bench_backbone(
        sizes=(64,),
        runtimes=("onnx", "torch-plain"),
        frames=2,
        warmup=1,
        backbone_path=ckpt,
        progress=False,
    )
    assert [(r["size"], r["runtime"]) for r in res["rows"]] == [(64, "onnx"), (64, "torch-plain")]


def test_onnx_runtime_leaves_the_process_float_state_alone(ckpt):
    """Running the ONNX path must not switch the calling thread to flush-to-zero: that
    silently changed every later float operation of the process (the fuzz tests' float
    generator refuses to run under it)."""
    bb = Backbone.load(ckpt, runtime="onnx")
    bb.features(np.zeros((64, 64, 3), np.uint8))
    tiny = np.float32(1e-40)  # a subnormal float32
    assert tiny * np.float32(1.0) > 0
