import json
import subprocess
import sys

from grasp.cli import build_parser, main


def test_help_lists_examples() -> None:
    text = build_parser().format_help()
    assert "examples:" in text


def test_no_command_prints_help_and_fails(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main([]) == 2


def test_module_entry_point_runs() -> None:
    r = subprocess.run([sys.executable, "-m", "grasp", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "grasp" in r.stdout


#: What building the parser, or printing any command's help, must not load: each command
#: imports these when it runs.
HEAVY = (
    "numpy",
    "torch",
    "mujoco",
    "fastapi",
    "sqlalchemy",
    "matplotlib",
    "cv2",
    "pydantic",
    "serial",
    "PIL",
    "onnxruntime",
)


def test_help_imports_no_heavy_module() -> None:
    probe = (
        "import sys\n"
        "from grasp.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print('loaded:', [m for m in {HEAVY!r} if m in sys.modules])\n"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert "usage: grasp" in r.stdout
    assert r.stdout.strip().splitlines()[-1] == "loaded: []"


def test_every_subcommands_help_imports_no_heavy_module() -> None:
    """The help path of every subcommand, down the whole tree, in one fresh interpreter."""
    probe = (
        "import argparse, json, sys\n"
        "from grasp.cli import build_parser\n"
        "seen = []\n"
        "def walk(p, path):\n"
        "    p.format_help(); seen.append(path)\n"
        "    for a in p._actions:\n"
        "        if isinstance(a, argparse._SubParsersAction):\n"
        "            for name, sub in a.choices.items():\n"
        "                walk(sub, path + [name])\n"
        "walk(build_parser(), [])\n"
        f"print(json.dumps([len(seen), [m for m in {HEAVY!r} if m in sys.modules]]))\n"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    count, loaded = json.loads(r.stdout.strip().splitlines()[-1])
    assert count > 30  # the walk reached the leaves, not only the top level
    assert loaded == []


def test_every_seed_option_refuses_negatives(capsys) -> None:  # type: ignore[no-untyped-def]
    import pytest

    commands = [
        ["sim", "dataset", "--out", "x"],
        ["sim", "wide", "--out", "x"],
        ["train", "--model", "bmlp", "--data", "d", "--out", "o"],
        ["calibrate", "--run", "r", "--data", "d"],
        ["predict", "--run", "r", "--image", "i.png"],
        ["evaluate", "--run", "r", "--data", "d"],
        ["pretrain"],
        ["experiment", "--out", "o"],
        ["bench", "autonomy"],
        ["study", "add", "P01"],
        ["study", "simulate", "--out", "o"],
    ]
    for argv in commands:
        with pytest.raises(SystemExit) as e:
            main([*argv, "--seed", "-1"])
        assert e.value.code == 2, argv
        assert "seed -1 must be >= 0" in capsys.readouterr().err, argv


def test_seed_is_defined_once() -> None:
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    packages = ("core", "sim", "models", "hardware", "server", "grasp")
    defining = sorted(
        str(p.relative_to(root))
        for pkg in packages
        for p in (root / pkg).rglob("*.py")
        if '"--seed"' in p.read_text()
    )
    assert defining == ["core/cliargs.py"]
