import pytest
import torch

from core.errors import UserError
from models.backbone.mobilenetv2 import mobilenet_v2
from models.backbone.weights import (
    IMAGENET_NORMALIZE,
    find_hub_weights,
    import_weights,
    load_checkpoint,
    read_state_dict,
    save_checkpoint,
)


def _torchvision_like_file(path, num_classes=1000, drop_nbt=False):
    torch.manual_seed(1)
    sd = mobilenet_v2(num_classes=num_classes).state_dict()
    sd = {
        k: (v + 0.01 * torch.randn_like(v) if v.is_floating_point() else v) for k, v in sd.items()
    }
    if drop_nbt:  # what files saved by old PyTorch versions look like
        sd = {k: v for k, v in sd.items() if not k.endswith("num_batches_tracked")}
    torch.save(sd, path)
    return sd


def test_import_built_torchvision_file(tmp_path):
    src = tmp_path / "mobilenet_v2-b0353104.pth"
    sd = _torchvision_like_file(src, drop_nbt=True)
    out = tmp_path / "ck" / "backbone.pt"
    ck = import_weights(src, out, input_size=160, half=False)
    assert out.exists()
    assert ck.num_classes == 1000 and ck.input_size == 160
    assert ck.normalize == IMAGENET_NORMALIZE
    assert ck.meta["source_file"] == src.name and len(ck.meta["source_sha256"]) == 64
    for k, v in sd.items():
        assert torch.equal(ck.state_dict[k], v), k
    again = load_checkpoint(out)
    assert again.digest == ck.digest
    net = again.model()
    assert not net.training


def test_half_precision_checkpoint_is_small_and_close(tmp_path):
    src = tmp_path / "w.pth"
    sd = _torchvision_like_file(src)
    out = tmp_path / "b.pt"
    ck = import_weights(src, out)
    assert out.stat().st_size < 9e6  # fp16 kernels: about half of the 14 MB fp32
    w = sd["features.18.0.weight"]
    assert torch.allclose(ck.state_dict["features.18.0.weight"], w, rtol=1e-3, atol=1e-4)
    # BN statistics stay float32 exactly.
    assert torch.equal(
        ck.state_dict["features.5.conv.3.running_var"], sd["features.5.conv.3.running_var"]
    )


def test_wrapped_and_prefixed_state_dicts(tmp_path):
    sd = mobilenet_v2(num_classes=3).state_dict()
    p = tmp_path / "wrapped.pth"
    torch.save({"epoch": 3, "state_dict": {"module." + k: v for k, v in sd.items()}}, p)
    got, n = read_state_dict(p)
    assert n == 3 and set(got) == set(sd)


def test_missing_and_unexpected_keys_named(tmp_path):
    sd = mobilenet_v2().state_dict()
    del sd["features.3.conv.1.0.weight"]
    sd["head.extra"] = torch.zeros(1)
    p = tmp_path / "bad.pth"
    torch.save(sd, p)
    with pytest.raises(UserError) as e:
        read_state_dict(p)
    msg = str(e.value)
    assert str(p) in msg and "features.3.conv.1.0.weight" in msg and "head.extra" in msg


def test_wrong_shape_named(tmp_path):
    sd = mobilenet_v2().state_dict()
    sd["features.4.conv.0.0.weight"] = torch.zeros(10, 10, 1, 1)
    p = tmp_path / "shape.pth"
    torch.save(sd, p)
    with pytest.raises(UserError, match=r"features\.4\.conv\.0\.0\.weight is \(10, 10, 1, 1\)"):
        read_state_dict(p)


def test_corrupt_and_missing_files(tmp_path):
    p = tmp_path / "corrupt.pth"
    p.write_bytes(b"\x80\x02 this is not a checkpoint")
    with pytest.raises(UserError, match=r"corrupt\.pth"):
        read_state_dict(p)
    with pytest.raises(UserError, match="no such file"):
        read_state_dict(tmp_path / "absent.pth")
    # A truncated real file is also reported, and the output is not written.
    good = tmp_path / "good.pth"
    _torchvision_like_file(good)
    trunc = tmp_path / "trunc.pth"
    trunc.write_bytes(good.read_bytes()[:100_000])
    out = tmp_path / "out.pt"
    with pytest.raises(UserError, match=r"trunc\.pth"):
        import_weights(trunc, out)
    assert not out.exists()


def test_existing_output_kept_without_overwrite(tmp_path):
    src = tmp_path / "w.pth"
    _torchvision_like_file(src)
    out = tmp_path / "b.pt"
    out.write_bytes(b"keep me")
    with pytest.raises(UserError, match="--overwrite"):
        import_weights(src, out)
    assert out.read_bytes() == b"keep me"
    import_weights(src, out, overwrite=True)
    assert load_checkpoint(out).num_classes == 1000


def test_load_checkpoint_rejects_plain_state_dict(tmp_path):
    p = tmp_path / "plain.pth"
    torch.save(mobilenet_v2().state_dict(), p)
    with pytest.raises(UserError, match="grasp weights import"):
        load_checkpoint(p)


def test_class_names_must_match(tmp_path):
    sd = mobilenet_v2(num_classes=4).state_dict()
    with pytest.raises(UserError, match="3 class names"):
        save_checkpoint(tmp_path / "c.pt", sd, input_size=128, class_names=["a", "b", "c"])
    ck = save_checkpoint(tmp_path / "c.pt", sd, input_size=128, class_names=list("abcd"))
    assert ck.class_names == ("a", "b", "c", "d") and ck.normalize is None


def test_hub_cache_lookup(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    assert find_hub_weights() is None
    d = tmp_path / "hub" / "checkpoints"
    d.mkdir(parents=True)
    _torchvision_like_file(d / "mobilenet_v2-7ebf99e0.pth")
    assert find_hub_weights() == d / "mobilenet_v2-7ebf99e0.pth"
    ck = import_weights(None, tmp_path / "b.pt")
    assert ck.meta["source_file"] == "mobilenet_v2-7ebf99e0.pth"


def test_cli_weights_import_and_show(tmp_path, capsys):
    from grasp.cli import main

    src = tmp_path / "w.pth"
    _torchvision_like_file(src)
    out = tmp_path / "b.pt"
    assert main(["weights", "import", str(src), "--out", str(out), "--size", "128"]) == 0
    assert "1000 classes" in capsys.readouterr().out
    assert main(["weights", "show", str(out)]) == 0
    assert '"input_size": 128' in capsys.readouterr().out
    # Bad input: exit 2 with a one-line message, existing output untouched.
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"nope")
    before = out.read_bytes()
    assert main(["weights", "import", str(bad), "--out", str(out), "--overwrite"]) == 2
    assert "bad.pth" in capsys.readouterr().err
    assert out.read_bytes() == before


def test_cli_help_has_examples(capsys):
    from grasp.cli import main

    for cmd in (["weights"], ["weights", "import"], ["pretrain"], ["features", "extract"]):
        with pytest.raises(SystemExit):
            main([*cmd, "--help"])
        assert "examples:" in capsys.readouterr().out
