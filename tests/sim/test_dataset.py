"""Dataset generator and reader on a micro preset rendered by the real simulated world."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from core.errors import UserError
from sim import scene
from sim.dataset import (
    MANIFEST,
    SPLIT_INFO,
    generate,
    load_split,
    plan_split,
    read_manifest,
)
from sim.presets import ALL_SPLITS, PRESETS, Preset, get_preset

MICRO = Preset(
    name="micro",
    size=24,
    fps=4.0,
    train_backgrounds=1,
    sets_per_background=1,
    permutations=2,
    val_per_target=1,
    test_permutations=1,
    insf_per_target=1,
    storage="raw",
    shard_frames=40,
)

TRAINING = ("train", "val", "insf_train", "grtj_train", "grtj_val")


@pytest.fixture(scope="module")
def micro(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("micro")
    generate(root, MICRO, seed=3, progress=False)
    return root


def test_manifest_lists_every_split_with_counts(micro: Path) -> None:
    m = read_manifest(micro)
    assert m["preset"] == "micro" and m["seed"] == 3 and m["image_size"] == 24
    assert m["class_names"] == [o.name for o in scene.DEFINED_TARGETS]
    assert {"numpy", "mujoco"} <= set(m["versions"])
    assert set(m["splits"]) == set(ALL_SPLITS)
    for name, s in m["splits"].items():
        split = load_split(micro, name)
        assert len(split) == s["frames"] == len(split.labels["frame"])
        assert len(list(split.trials())) == s["trials"] == len(plan_split(MICRO, name, 3))
        assert len(s["hash"]) == 64
    # counts follow the recipe: per background per target 2 trials, 1 of them validation
    assert m["splits"]["train"]["trials"] == 4 and m["splits"]["val"]["trials"] == 4
    assert m["splits"]["clean"]["trials"] == 4 and m["splits"]["ufbg"]["trials"] == 4


def test_frames_and_labels_are_consistent(micro: Path) -> None:
    split = load_split(micro, "clean")
    frames = split.frames
    assert len(split.info["shards"]) > 1  # several shards, read across the boundary
    one = frames[0]
    assert one.shape == (24, 24, 3) and one.dtype == np.uint8
    batches = list(frames.iter_batches(7))
    assert sum(len(b) for b in batches) == len(frames)
    np.testing.assert_array_equal(np.concatenate(batches), frames[0 : len(frames)])
    assert frames[len(frames) - 1].shape == (24, 24, 3)
    with pytest.raises(IndexError):
        frames[len(frames)]
    for trial, rng in split.trials():
        steps = split.labels["step"][rng]
        np.testing.assert_array_equal(steps, np.arange(len(steps)))
        t = split.labels["time"][rng]
        assert np.all(np.diff(t) > 0)
        assert np.all(split.labels["trial"][rng] == trial)
        # one target per trial, the object the permutation put in that slot
        slot = int(split.labels["target_slot"][rng][0])
        perm = tuple(int(c) for c in str(split.labels["permutation"][rng][0]))
        assert int(split.labels["target"][rng][0]) == perm[slot]
        # the camera ends closer to the target than it started
        d = split.labels["distance"][rng]
        assert d[-1] < d[0]
    lab = split.labels
    np.testing.assert_array_equal(lab["evident"], lab["segment"] == "E")
    np.testing.assert_allclose(
        lab["speed"], np.sqrt(lab["vel_x"] ** 2 + lab["vel_y"] ** 2 + lab["vel_z"] ** 2), rtol=1e-5
    )
    assert not np.all(frames[0] == frames[0][0, 0])  # not a blank image


def test_no_leakage_into_training_splits(micro: Path) -> None:
    for name in TRAINING:
        lab = load_split(micro, name).labels
        assert scene.HELDOUT_BACKGROUND not in set(lab["background"].tolist())
        assert set(lab["background"].tolist()) <= set(scene.TRAIN_BACKGROUNDS)
        assert lab["target_defined"].all() and not lab["undefined"].any()
        assert (lab["target"] >= 0).all()
        undefined_names = {o.name for o in scene.UNDEFINED_TARGETS}
        assert not undefined_names & set(lab["target_name"].tolist())
        assert "F" not in set(lab["segment"].tolist())
    ufbg = load_split(micro, "ufbg").labels
    assert set(ufbg["background"].tolist()) == {scene.HELDOUT_BACKGROUND}
    udtg = load_split(micro, "udtg").labels
    assert udtg["undefined"].all() and (udtg["target"] == -1).any()
    assert set(udtg["target_name"][udtg["target"] == -1].tolist()) <= {
        o.name for o in scene.UNDEFINED_TARGETS
    }
    for name in ("clean", "noisy", "udtg", "grtj_clean"):
        assert scene.HELDOUT_BACKGROUND not in set(load_split(micro, name).labels["background"])


def test_artifacts_only_where_the_recipe_asks(micro: Path) -> None:
    for name in ("clean", "ufbg", "udtg", "grtj_clean"):
        assert set(load_split(micro, name).labels["artifact"].tolist()) == {"none"}
    noisy = load_split(micro, "noisy").labels["artifact"]
    assert 0.6 < float((noisy != "none").mean()) < 0.95  # 80% of the Noisy set


def test_no_leakage_in_the_paper_plan() -> None:
    paper = PRESETS["paper"]
    train = plan_split(paper, "train", 0)
    val = plan_split(paper, "val", 0)
    assert len(train) == 340 * 4 and len(val) == 44 * 4
    for k in range(4):
        assert sum(s.permutation[s.target_slot] == k for s in train) == 340
        assert sum(s.permutation[s.target_slot] == k for s in val) == 44
    for specs in (train, val, plan_split(paper, "insf_train", 0)):
        assert all(s.background in scene.TRAIN_BACKGROUNDS and not s.undefined for s in specs)
        assert not any(s.allow_f for s in specs)
    assert len(plan_split(paper, "insf_train", 0)) == 20
    for name in ("clean", "noisy", "udtg"):
        specs = plan_split(paper, name, 0)
        assert len(specs) == 24 * 4 * 4
    ufbg = plan_split(paper, "ufbg", 0)
    assert len(ufbg) == 24 * 4 and {s.background for s in ufbg} == {scene.HELDOUT_BACKGROUND}


def test_same_seed_same_hash_and_splits_are_independent(micro: Path, tmp_path: Path) -> None:
    m = read_manifest(micro)
    again = generate(tmp_path / "a", MICRO, seed=3, splits=["val", "grtj_val"], progress=False)
    assert again["splits"]["val"]["hash"] == m["splits"]["val"]["hash"]
    assert again["splits"]["grtj_val"]["hash"] == m["splits"]["grtj_val"]["hash"]
    other = generate(tmp_path / "b", MICRO, seed=4, splits=["val"], progress=False)
    assert other["splits"]["val"]["hash"] != m["splits"]["val"]["hash"]


def test_resume_skips_complete_splits(micro: Path) -> None:
    before = (micro / "train" / SPLIT_INFO).stat().st_mtime_ns

    def no_world(size: int) -> object:
        raise AssertionError("nothing should be rendered when every split is complete")

    m = generate(micro, MICRO, seed=3, progress=False, world_factory=no_world)  # type: ignore[arg-type]
    assert set(m["splits"]) == set(ALL_SPLITS)
    assert (micro / "train" / SPLIT_INFO).stat().st_mtime_ns == before


def test_interrupted_split_never_looks_complete(tmp_path: Path) -> None:
    from sim.world import World

    class Failing(World):  # type: ignore[misc]
        renders = 0

        def render(self) -> np.ndarray:
            Failing.renders += 1
            if Failing.renders > 30:
                raise KeyboardInterrupt
            return np.asarray(super().render())

    root = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        generate(
            root,
            MICRO,
            seed=1,
            splits=["val", "clean"],
            progress=False,
            world_factory=lambda s: Failing(width=s, height=s),
        )
    m = json.loads((root / MANIFEST).read_text())
    complete = {p.parent.name for p in root.glob(f"*/{SPLIT_INFO}")}
    assert complete == set(m["splits"])  # only what the manifest lists looks complete
    assert "clean" not in complete
    assert not [p for p in root.iterdir() if p.name.startswith(".")]  # no partial leftovers
    with pytest.raises(UserError):
        load_split(root, "clean")
    # re-running finishes the job with the same data a clean run gives
    m2 = generate(root, MICRO, seed=1, splits=["val", "clean"], progress=False)
    ref = generate(tmp_path / "ref", MICRO, seed=1, splits=["clean"], progress=False)
    assert m2["splits"]["clean"]["hash"] == ref["splits"]["clean"]["hash"]


def test_processes_adding_splits_to_one_folder_keep_each_others_splits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two renderers of different splits into one folder (an experiment's units on a
    cluster): the one that finishes last must not drop the other's split from the
    manifest. Here the second one runs and finishes while the first renders."""
    import importlib

    # the module (sim.dataset.generate is also the name of its function)
    dataset_mod = importlib.import_module("sim.dataset.generate")

    root = tmp_path / "ds"
    generate(root, MICRO, seed=2, splits=[], progress=False)  # the manifest, no splits yet
    write_split = dataset_mod._write_split

    def interleaved(final: Path, *args: object, **kwargs: object) -> object:
        if final.name == "val":
            generate(root, MICRO, seed=2, splits=["grtj_val"], progress=False)
        return write_split(final, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(dataset_mod, "_write_split", interleaved)
    m = generate(root, MICRO, seed=2, splits=["val"], progress=False)
    assert set(m["splits"]) == {"val", "grtj_val"}
    assert set(read_manifest(root)["splits"]) == {"val", "grtj_val"}
    assert load_split(root, "grtj_val").labels["target"].size > 0


def test_jpeg_storage_round_trip(tmp_path: Path) -> None:
    jp = dataclasses.replace(MICRO, storage="jpeg", size=32, fps=15.0, shard_frames=25)
    generate(tmp_path, jp, seed=0, splits=["grtj_val"], progress=False)
    split = load_split(tmp_path, "grtj_val")
    assert split.info["storage"] == "jpeg"
    assert list(tmp_path.glob("grtj_val/frames-*.npz"))
    img = split.frames[len(split) // 2]
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    assert len(split.info["shards"]) > 1
    assert split.frames[[0, 3, len(split) - 1]].shape == (3, 32, 32, 3)
    # JPEG is lossy but close to the raw rendering of the same data
    raw = dataclasses.replace(jp, storage="raw")
    generate(tmp_path / "raw", raw, seed=0, splits=["grtj_val"], progress=False)
    ref = load_split(tmp_path / "raw", "grtj_val")
    diff = np.abs(split.frames[0:40].astype(int) - ref.frames[0:40].astype(int)).mean()
    assert diff < 8.0


def test_bad_input_is_refused_and_nothing_is_damaged(micro: Path, tmp_path: Path) -> None:
    with pytest.raises(UserError, match="unknown preset"):
        get_preset("huge")
    with pytest.raises(UserError, match="--size"):
        get_preset("tiny", size=3)
    with pytest.raises(UserError, match="--seed"):
        generate(tmp_path / "x", MICRO, seed=-1, progress=False)
    with pytest.raises(UserError, match="unknown split"):
        generate(tmp_path / "x", MICRO, splits=["training"], progress=False)
    assert not (tmp_path / "x").exists()
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("keep me")
    with pytest.raises(UserError, match="not empty"):
        generate(busy, MICRO, progress=False)
    assert [p.name for p in busy.iterdir()] == ["notes.txt"]
    # a dataset made with other settings is not touched without --overwrite
    before = (micro / MANIFEST).read_text()
    with pytest.raises(UserError, match="other settings"):
        generate(micro, MICRO, seed=99, progress=False)
    assert (micro / MANIFEST).read_text() == before
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(UserError):
        generate(blocker / "sub", MICRO, progress=False)
    with pytest.raises(UserError):
        generate(blocker, MICRO, progress=False)
    with pytest.raises(UserError, match="not in"):
        load_split(tmp_path, "train")
    with pytest.raises(UserError, match="no dataset"):
        read_manifest(tmp_path)


def test_overwrite_replaces_a_dataset(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    generate(root, MICRO, seed=0, splits=["val", "grtj_val"], progress=False)
    m = generate(root, MICRO, seed=5, splits=["val"], overwrite=True, progress=False)
    assert set(m["splits"]) == {"val"} and m["seed"] == 5
    assert not (root / "grtj_val").exists()
    assert read_manifest(root)["seed"] == 5


def test_worker_processes_give_the_same_data(micro: Path, tmp_path: Path) -> None:
    m = generate(tmp_path, MICRO, seed=3, splits=["val", "grtj_val"], workers=2, progress=False)
    ref = read_manifest(micro)["splits"]
    assert m["splits"]["val"]["hash"] == ref["val"]["hash"]
    assert m["splits"]["grtj_val"]["hash"] == ref["grtj_val"]["hash"]
    with pytest.raises(UserError, match="workers"):
        generate(tmp_path / "w", MICRO, workers=0, progress=False)


def test_cli_writes_a_split_and_refuses_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from grasp.cli import main

    out = tmp_path / "cli"
    rc = main(
        [
            "sim",
            "dataset",
            "--preset",
            "tiny",
            "--out",
            str(out),
            "--size",
            "16",
            "--splits",
            "grtj_ufbg",
            "--no-progress",
        ]
    )
    assert rc == 0
    assert load_split(out, "grtj_ufbg").frames[0].shape == (16, 16, 3)
    assert "grtj_ufbg" in capsys.readouterr().out
    before = (out / MANIFEST).read_text()
    assert main(["sim", "dataset", "--preset", "huge", "--out", str(out)]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["sim", "dataset", "--preset", "tiny", "--out", str(out), "--seed", "7"]) == 2
    err = capsys.readouterr().err
    assert "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert (out / MANIFEST).read_text() == before
    assert main(["sim", "dataset", "--preset", "tiny", "--out", str(out), "--splits", "bogus"]) == 2
    with pytest.raises(SystemExit):
        main(["sim", "dataset", "--help"])
    assert "examples:" in capsys.readouterr().out


def test_raw_slices_across_shards_match_single_frames(micro: Path) -> None:
    frames = load_split(micro, "clean").frames
    n = len(frames)
    block = frames[5 : n - 3]  # spans every shard boundary
    assert block.shape[0] == n - 8
    for j in (0, 34, 35, 36, n - 9):
        np.testing.assert_array_equal(block[j], frames[5 + j])
    assert frames[3:3].shape[0] == 0
    np.testing.assert_array_equal(frames[10:0:-3][0], frames[10])
