import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cliargs import Commands
from core.errors import UserError
from sim import cli as sim_cli


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="grasp")
    sim_cli.register(Commands(parser, dest="command", metavar="COMMAND"))
    return parser


def _run(argv: list[str]) -> int:
    args = _parser().parse_args(["sim", *argv])
    return int(args.func(args))


def test_every_subcommand_has_examples() -> None:
    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sim = sub.choices["sim"]
    assert "examples:" in sim.format_help()
    simsub = next(a for a in sim._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("render", "bench", "view", "wide"):
        assert "examples:" in simsub.choices[name].format_help(), name


def test_render_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "v.png"
    assert _run(["render", "--out", str(out), "--size", "48", "--background", "bg3",
                 "--permutation", "23"]) == 0  # fmt: skip
    img = cv2.imread(str(out))
    assert img.shape == (48, 48, 3) and img.std() > 5
    assert "bg3" in capsys.readouterr().out


def test_render_segmentation_and_pose(tmp_path: Path) -> None:
    out = tmp_path / "s.png"
    assert _run(["render", "--out", str(out), "--size", "48", "--segmentation", "--undefined",
                 "--position", "0,-0.75,1.1", "--forward", "0,1,-0.5"]) == 0  # fmt: skip
    img = cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB).reshape(-1, 3)
    colours = {tuple(c) for c in np.unique(img, axis=0)}
    assert colours <= {tuple(c) for c in sim_cli.SEGMENTATION_COLOURS}
    assert len(colours) == 5  # four slots and the rest


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--background", "kitchen"], "bg0, bg1"),
        (["--permutation", "0,0,1,2"], "ordering"),
        (["--permutation", "24"], "0..23"),
        (["--position", "1,2"], "--position"),
        (["--forward", "0,0,0"], "--forward"),
        (["--size", "4"], "--size"),
    ],
)
def test_render_bad_input_leaves_existing_file(
    tmp_path: Path, argv: list[str], message: str
) -> None:
    out = tmp_path / "keep.png"
    out.write_bytes(b"precious")
    with pytest.raises(UserError, match=message):
        _run(["render", "--out", str(out), *argv])
    assert out.read_bytes() == b"precious"


def test_render_unwritable_out(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="does not exist"):
        _run(["render", "--out", str(tmp_path / "missing" / "v.png")])
    with pytest.raises(UserError, match="folder"):
        _run(["render", "--out", str(tmp_path)])
    with pytest.raises(UserError, match=r"\.png"):
        _run(["render", "--out", str(tmp_path / "v.jpg")])


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["bench", "--frames", "6", "--repeats", "2", "--size", "32", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["fps"] > 0 and len(res["fps_runs"]) == 2 and res["size"] == 32
    with pytest.raises(UserError):
        _run(["bench", "--frames", "0"])


def test_parse_helpers() -> None:
    assert sim_cli.parse_permutation("3,1,0,2") == (3, 1, 0, 2)
    assert sim_cli.parse_permutation("0") == (0, 1, 2, 3)
    assert np.allclose(sim_cli.parse_vector("1,2.5,-3", "--x"), [1, 2.5, -3])


def test_wide_contact_sheet(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "w.png"
    assert _run(["wide", "--out", str(out), "--n", "3", "--size", "32"]) == 0
    assert cv2.imread(str(out)).shape == (64, 64, 3)  # 2x2 grid, one cell empty
    assert "wrote" in capsys.readouterr().out
    with pytest.raises(UserError):
        _run(["wide", "--out", str(out), "--n", "0"])
