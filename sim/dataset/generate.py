"""Writing a dataset: every split is written in a temporary folder and renamed when
complete, so an interrupted run never leaves a split that looks complete; a re-run with the
same settings skips the splits that are there."""

from __future__ import annotations

import contextlib
import logging
import platform
import shutil
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from core.atomic import atomic_dir, prepare_output_dir, write_json_atomic
from core.errors import UserError
from sim import scene
from sim.dataset.format import FORMAT_VERSION, LABEL_COLUMNS, LABELS, MANIFEST, SPLIT_INFO
from sim.dataset.plan import make_trajectory, plan_split, splits_for, trial_rng
from sim.dataset.reader import read_manifest
from sim.dataset.render import WorldFactory, _default_world, _Renderer
from sim.dataset.storage import _hash_labels, _ShardWriter
from sim.presets import ALL_SPLITS, Preset, SplitRecipe, recipe
from sim.trajectories import Layout

log = logging.getLogger(__name__)


def _config(preset: Preset, seed: int) -> dict[str, Any]:
    return {"format": FORMAT_VERSION, "preset": preset.as_dict(), "seed": int(seed)}


def _versions() -> dict[str, str]:
    import mujoco

    return {
        "numpy": np.__version__,
        "mujoco": str(mujoco.__version__),
        "opencv": str(cv2.__version__),
        "python": platform.python_version(),
    }


#: Lock file beside the manifest, held while a split is added to it.
MANIFEST_LOCK = "manifest.lock"


@contextlib.contextmanager
def _manifest_lock(out: Path) -> Iterator[None]:
    import fcntl

    with open(out / MANIFEST_LOCK, "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def generate(
    out: Path | str,
    preset: Preset,
    *,
    seed: int = 0,
    splits: Sequence[str] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    world_factory: WorldFactory | None = None,
    layout: Layout | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """Write the splits of ``preset`` under ``out``; returns the manifest.

    ``workers`` > 1 renders trials in that many processes (each with its own world; the
    factory must then be picklable); the data are the same as with one.

    Splits already complete with the same settings are kept (resume). Raises UserError for
    an output folder that holds something else (unless ``overwrite``) or cannot be written.
    """
    out = Path(out)
    names = list(splits) if splits is not None else splits_for(preset)
    for name in names:
        recipe(name)  # UserError for unknown names
    if int(seed) < 0:
        raise UserError(f"--seed must be a non-negative integer; got {seed}")
    if not 1 <= workers <= 64:
        raise UserError(f"--workers must be between 1 and 64; got {workers}")
    if preset.storage not in ("jpeg", "raw"):
        raise UserError(f"preset {preset.name}: storage must be 'jpeg' or 'raw'")
    config = _config(preset, seed)

    manifest: dict[str, Any] | None = None
    if (out / MANIFEST).is_file() and not overwrite:
        old = read_manifest(out)
        if old.get("config") != config:
            raise UserError(
                f"output folder {out} holds a dataset made with other settings "
                f"(preset {old.get('preset')}, seed {old.get('seed')}); "
                "pass --overwrite to replace it or choose another --out"
            )
        manifest = old
        prepare_output_dir(out, overwrite=True)  # writable?
    else:
        prepare_output_dir(out, overwrite=overwrite)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"cannot create {out}: {e.strerror}") from None

    if manifest is None:
        if overwrite and (out / MANIFEST).is_file():
            # the old dataset's splits that this run does not regenerate are stale
            for name in ALL_SPLITS:
                if name not in names and (out / name / SPLIT_INFO).is_file():
                    shutil.rmtree(out / name)
        manifest = {
            "config": config,
            "preset": preset.name,
            "seed": int(seed),
            "image_size": preset.size,
            "fps": preset.fps,
            "storage": preset.storage,
            "versions": _versions(),
            "class_names": [o.name for o in scene.DEFINED_TARGETS],
            "undefined_names": [o.name for o in scene.UNDEFINED_TARGETS],
            "backgrounds": {
                "train": list(scene.TRAIN_BACKGROUNDS[: preset.train_backgrounds]),
                "heldout": scene.HELDOUT_BACKGROUND,
            },
            "splits": {},
        }
        write_json_atomic(out / MANIFEST, manifest)
        fresh = True
    else:
        fresh = False

    lay = layout if layout is not None else Layout.from_scene()
    factory = world_factory if world_factory is not None else _default_world
    renderer = _Renderer(factory, preset, lay, workers)
    try:
        for name in names:
            done = manifest["splits"].get(name)
            if not fresh and done and (out / name / SPLIT_INFO).is_file():
                log.info("split %s already complete, skipping", name)
                continue
            info = _write_split(out / name, renderer, preset, name, seed, lay, progress)
            entry = {
                "trials": info["trials"],
                "frames": info["frames"],
                "hash": info["hash"],
                "bytes": info["bytes"],
                "seconds": info["seconds"],
            }
            # Other processes may be rendering other splits into the same folder (the
            # experiment's units, on Ray): merge into the manifest as it is now, under a
            # lock, so that no one's split is dropped from it.
            with _manifest_lock(out):
                current = read_manifest(out) if (out / MANIFEST).is_file() else manifest
                if current.get("config") != config:
                    raise UserError(f"the dataset in {out} was replaced while rendering {name}")
                current["splits"][name] = entry
                write_json_atomic(out / MANIFEST, current)
            manifest = current
    finally:
        renderer.close()
    return manifest


def _write_split(
    final: Path,
    renderer: _Renderer,
    preset: Preset,
    name: str,
    seed: int,
    layout: Layout,
    progress: bool,
) -> dict[str, Any]:
    from tqdm import tqdm

    rec: SplitRecipe = recipe(name)
    specs = plan_split(preset, name, seed)
    # trajectories are cheap: draw them once here only to size the progress bar
    total = sum(len(make_trajectory(s, trial_rng(seed, s), layout, preset.fps)) for s in specs)
    t0 = time.perf_counter()
    with atomic_dir(final) as tmp:
        writer = _ShardWriter(tmp, preset.storage, preset.shard_frames, preset.jpeg_quality)
        columns: dict[str, list[np.ndarray]] = {}
        bar = tqdm(total=total, desc=name, unit="frame", disable=not progress, leave=False)
        with contextlib.closing(bar):
            for payload, labels in renderer.trials(specs, seed):
                writer.add(payload)
                for k, v in labels.items():
                    columns.setdefault(k, []).append(v)
                bar.update(len(payload))
        shards = writer.close()
        labels_all = {k: np.concatenate(v) for k, v in columns.items()}
        labels_all["frame"] = np.arange(total, dtype=np.int64)
        np.savez_compressed(tmp / LABELS, **labels_all)  # type: ignore[arg-type]
        h = writer.hash
        _hash_labels(h, labels_all)
        info = {
            "name": name,
            "kind": rec.kind,
            "recipe": {
                "source": rec.source,
                "backgrounds": rec.backgrounds,
                "undefined": rec.undefined,
                "allow_f": rec.allow_f,
                "artifact_rate": rec.artifact_rate,
            },
            "storage": preset.storage,
            "image_size": preset.size,
            "fps": preset.fps,
            "trials": len(specs),
            "frames": total,
            "shards": shards,
            "columns": LABEL_COLUMNS,
            "hash": h.hexdigest(),
            "bytes": writer.bytes_written + (tmp / LABELS).stat().st_size,
            "seconds": round(time.perf_counter() - t0, 3),
        }
        write_json_atomic(tmp / SPLIT_INFO, info)
    log.info("split %s: %d trials, %d frames in %.1f s", name, len(specs), total, info["seconds"])
    return info
