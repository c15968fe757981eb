from pathlib import Path

import pytest
import torch

from core.errors import UserError
from models.inference.calibration import Calibrator
from models.inference.checkpoint import (
    CheckpointError,
    RunConfig,
    load_run,
    save_calibrator,
    save_run,
)
from models.inference.heads import HeadSpec, build_head


def _save(tmp: Path, kind: str = "bmlp", k: int = 3) -> RunConfig:
    spec = HeadSpec(kind, in_dim=10, num_classes=k, hidden=8)
    cfg = RunConfig(
        head=spec, class_names=tuple(f"c{i}" for i in range(k)), feature_dim=10, backbone_id="abc"
    )
    torch.manual_seed(0)
    save_run(tmp, cfg, build_head(spec), metrics={"val_accuracy": 0.5})
    return cfg


def test_round_trip(tmp_path: Path) -> None:
    cfg = _save(tmp_path, "bgru")
    save_calibrator(tmp_path, Calibrator(), {"ece_calibrated": 0.1})
    run = load_run(tmp_path, expect_kind="bgru", expect_classes=("c0", "c1", "c2"))
    assert run.config == cfg
    assert run.calibrator is not None
    assert run.metrics["val_accuracy"] == 0.5
    assert run.metrics["calibration"]["ece_calibrated"] == 0.1
    torch.manual_seed(0)
    ref = build_head(cfg.head)
    for k, v in ref.state_dict().items():
        torch.testing.assert_close(run.head.state_dict()[k], v)


def test_wrong_model_or_class_count_names_the_mismatch(tmp_path: Path) -> None:
    _save(tmp_path, "bmlp", 3)
    with pytest.raises(CheckpointError, match="bmlp model, expected bgru"):
        load_run(tmp_path, expect_kind="bgru")
    with pytest.raises(CheckpointError, match="3 classes"):
        load_run(tmp_path, expect_classes=("a", "b"))


def test_head_file_from_another_run(tmp_path: Path) -> None:
    _save(tmp_path / "a", "bmlp", 3)
    _save(tmp_path / "b", "bmlp", 5)
    (tmp_path / "a" / "head.pt").write_bytes((tmp_path / "b" / "head.pt").read_bytes())
    with pytest.raises(CheckpointError, match=r"head\.pt has 5 classes but config\.json says 3"):
        load_run(tmp_path / "a")
    _save(tmp_path / "c", "bgru", 3)
    (tmp_path / "a" / "head.pt").write_bytes((tmp_path / "c" / "head.pt").read_bytes())
    with pytest.raises(CheckpointError, match="holds a bgru head"):
        load_run(tmp_path / "a")


def test_corrupt_files_are_named(tmp_path: Path) -> None:
    _save(tmp_path)
    (tmp_path / "head.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"head\.pt is not a readable checkpoint"):
        load_run(tmp_path)
    (tmp_path / "config.json").write_text("{broken")
    with pytest.raises(CheckpointError, match=r"config\.json is not readable JSON"):
        load_run(tmp_path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_run(tmp_path / "nope")


def test_tampered_state_dict_shape(tmp_path: Path) -> None:
    _save(tmp_path)
    blob = torch.load(tmp_path / "head.pt", weights_only=True)
    blob["state_dict"]["fc2.weight"] = torch.zeros(3, 3)
    torch.save(blob, tmp_path / "head.pt")
    with pytest.raises(CheckpointError, match=r"fc2\.weight has shape"):
        load_run(tmp_path)


def test_errors_are_user_and_value_errors() -> None:
    assert issubclass(CheckpointError, UserError) and issubclass(CheckpointError, ValueError)
