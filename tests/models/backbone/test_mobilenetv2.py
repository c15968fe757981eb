import torch

from models.backbone.mobilenetv2 import FEATURE_DIM, MobileNetV2, mobilenet_v2

# A few keys exactly as torchvision.models.mobilenet_v2().state_dict() names them.
TORCHVISION_KEYS = [
    "features.0.0.weight",
    "features.0.1.running_mean",
    "features.0.1.num_batches_tracked",
    "features.1.conv.0.0.weight",
    "features.1.conv.0.1.bias",
    "features.1.conv.1.weight",
    "features.1.conv.2.running_var",
    "features.2.conv.0.0.weight",
    "features.2.conv.1.0.weight",
    "features.2.conv.2.weight",
    "features.2.conv.3.running_mean",
    "features.17.conv.3.weight",
    "features.18.0.weight",
    "features.18.1.running_var",
    "classifier.1.weight",
    "classifier.1.bias",
]


def test_torchvision_key_names_and_counts():
    net = mobilenet_v2()
    sd = net.state_dict()
    assert len(sd) == 314
    for k in TORCHVISION_KEYS:
        assert k in sd, k
    assert sum(p.numel() for p in net.parameters()) == 3_504_872
    assert tuple(sd["features.0.0.weight"].shape) == (32, 3, 3, 3)
    assert tuple(sd["features.1.conv.0.0.weight"].shape) == (32, 1, 3, 3)
    assert tuple(sd["features.2.conv.0.0.weight"].shape) == (96, 16, 1, 1)
    assert tuple(sd["features.18.0.weight"].shape) == (1280, 320, 1, 1)
    assert tuple(sd["classifier.1.weight"].shape) == (1000, 1280)


def test_state_dict_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    a = mobilenet_v2(num_classes=7)
    with torch.no_grad():  # non-trivial BN statistics
        a.train()(torch.rand(4, 3, 64, 64))
    a.eval()
    path = tmp_path / "sd.pt"
    torch.save(a.state_dict(), path)
    b = mobilenet_v2(num_classes=7)
    b.load_state_dict(torch.load(path, weights_only=True))
    b.eval()
    x = torch.rand(2, 3, 96, 96)
    with torch.no_grad():
        assert torch.equal(a(x), b(x))
        assert torch.equal(a.pooled_features(x), b.pooled_features(x))


def test_shapes_and_pooled_features():
    net = MobileNetV2(num_classes=5).eval()
    x = torch.rand(3, 3, 96, 96)
    with torch.no_grad():
        fmap = net.features(x)
        pooled = net.pooled_features(x)
        logits = net(x)
    assert fmap.shape == (3, FEATURE_DIM, 3, 3)
    assert pooled.shape == (3, FEATURE_DIM)
    assert torch.allclose(pooled, fmap.mean(dim=(2, 3)), atol=1e-6, rtol=1e-5)
    assert logits.shape == (3, 5)


def test_residual_only_where_shapes_match():
    net = mobilenet_v2()
    blocks = [net.features[i] for i in range(1, 18)]
    uses = [b.use_res_connect for b in blocks]  # type: ignore[union-attr]
    # Repeats within a stage (stride 1, same width) are residual; the first of each is not.
    stage_first = [False] * 7
    expected = [
        stage_first[0],
        stage_first[1],
        True,
        stage_first[2],
        True,
        True,
        stage_first[3],
        True,
        True,
        True,
        stage_first[4],
        True,
        True,
        stage_first[5],
        True,
        True,
        stage_first[6],
    ]
    assert uses == expected
