"""Dataset generator and reader: the splits of Section IV-B rendered from the simulated arm.

Layout on disk::

    DIR/manifest.json          preset, seed, versions, class names, counts and hash per split
    DIR/<split>/split.json     what the split holds (its presence marks the split complete)
    DIR/<split>/labels.npz     one row per frame (see LABEL_COLUMNS)
    DIR/<split>/frames-00000.npz   JPEG shards: ``data`` (all bytes) and ``offsets`` (n + 1)
    DIR/<split>/frames-00000.npy   or raw shards: uint8 (n, H, W, 3), memory-mapped on read

Every split is written in a temporary folder and renamed when complete, so an interrupted
run never leaves a split that looks complete; a re-run with the same settings skips the
splits that are there. Each trial draws its randomness from ``(seed, split, trial index)``,
so the same seed gives the same data and splits do not depend on each other.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import logging
import platform
import shutil
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from core.atomic import atomic_dir, prepare_output_dir, write_json_atomic
from core.errors import UserError
from sim import scene
from sim.artifacts import FrameContext, apply_artifact, draw_artifacts
from sim.presets import ALL_SPLITS, PRESETS, Preset, SplitRecipe, get_preset, recipe
from sim.trajectories import (
    GRASP_ORIENTATIONS,
    N_SEATS,
    Layout,
    Trajectory,
    human_trial,
    synthetic_trial,
)

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SPLIT_INFO = "split.json"
LABELS = "labels.npz"
_PERM_SHUFFLE_SEED = 20200424

#: Columns of a split's label table, one row per frame.
LABEL_COLUMNS: dict[str, str] = {
    "frame": "frame index in the split (0..n-1)",
    "trial": "trial index in the split",
    "step": "frame index within the trial",
    "time": "seconds since the start of the trial",
    "target": "class index of the target (index in DEFINED_TARGETS); -1 for an undefined target",
    "target_name": "name of the target object",
    "target_defined": "False for an undefined (UdTg) target",
    "target_slot": "table slot of the target (0..3, left to right)",
    "segment": "segment letter (SyTj A-F; GrTj R reach, E final approach, H halted)",
    "evident": "True on the evident segment E",
    "distance": "camera-to-target distance, metres",
    "vel_x": "camera velocity x, m/s",
    "vel_y": "camera velocity y, m/s",
    "vel_z": "camera velocity z, m/s",
    "speed": "camera speed, m/s",
    "background": "background name",
    "permutation": "class index per slot as a string, e.g. '2013'",
    "undefined": "True when the scene holds the two undefined targets",
    "artifact": "none, occlusion, irrelevant, blur or illumination",
    "kind": "sytj or grtj",
    "path": "SyTj path through the segment graph (e.g. ABDE); GrTj: seat-orientation",
    "cam_x": "camera position x, m",
    "cam_y": "camera position y, m",
    "cam_z": "camera position z, m",
    "fwd_x": "camera forward x",
    "fwd_y": "camera forward y",
    "fwd_z": "camera forward z",
    "roll": "forearm roll, degrees",
}


class WorldLike(Protocol):
    """The part of ``sim.world.World`` the generator uses."""

    def configure(self, background: str, permutation: tuple[int, ...], undefined: bool) -> None: ...

    def set_forearm_pose(
        self, position: np.ndarray, forward: np.ndarray, roll_deg: float = 0.0
    ) -> None: ...

    def render(self) -> np.ndarray: ...

    def close(self) -> None: ...


WorldFactory = Callable[[int], WorldLike]


def _default_world(size: int) -> WorldLike:
    from sim.world import World

    w: WorldLike = World(width=size, height=size)
    return w


# --------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class TrialSpec:
    """Everything that defines one trial; its randomness comes from (seed, split, index)."""

    split: str
    index: int
    kind: str
    background: str
    permutation: tuple[int, int, int, int]
    target_slot: int
    undefined: bool
    allow_f: bool
    artifact_rate: float
    seat: int = -1
    orientation: str = ""


def shuffled_permutations() -> list[tuple[int, int, int, int]]:
    """The 24 permutations in a fixed shuffled order (presets use the first n)."""
    perms = scene.permutations()
    order = np.random.default_rng(_PERM_SHUFFLE_SEED).permutation(len(perms))
    return [perms[int(i)] for i in order]


def _backgrounds(preset: Preset, which: str) -> list[str]:
    if which == "heldout":
        return [scene.HELDOUT_BACKGROUND]
    return list(scene.TRAIN_BACKGROUNDS[: preset.train_backgrounds])


def plan_split(preset: Preset, name: str, seed: int) -> list[TrialSpec]:
    """The trials of split ``name`` in generation order (background, set, permutation, slot)."""
    rec = recipe(name)
    perms = shuffled_permutations()
    cells: list[tuple[str, tuple[int, int, int, int], int]] = []
    if rec.source in ("train", "val"):
        val_wanted = rec.source == "val"
        if not 0 < preset.val_per_target < preset.trials_per_target_pool():
            raise UserError(
                f"preset {preset.name}: val_per_target must be between 1 and "
                f"{preset.trials_per_target_pool() - 1}"
            )
        for b, bg in enumerate(_backgrounds(preset, "train")):
            pool = [
                (s, p)
                for s in range(preset.sets_per_background)
                for p in perms[: preset.permutations]
            ]
            for k in range(scene.N_SLOTS):
                split_rng = np.random.default_rng([seed, _code("trainval"), b, k])
                val_idx = set(split_rng.permutation(len(pool))[: preset.val_per_target].tolist())
                for i, (_, p) in enumerate(pool):
                    if (i in val_idx) == val_wanted:
                        cells.append((bg, p, p.index(k)))
        cells.sort(key=lambda c: scene.BACKGROUNDS.index(c[0]))
    elif rec.source == "test":
        for bg in _backgrounds(preset, rec.backgrounds):
            for p in perms[: preset.test_permutations]:
                for slot in range(scene.N_SLOTS):
                    cells.append((bg, p, slot))
    else:  # insf: a few training trials per target, spread over the training backgrounds
        bgs = _backgrounds(preset, "train")
        pick = np.random.default_rng([seed, _code("insf")])
        for k in range(scene.N_SLOTS):
            for j in range(preset.insf_per_target):
                p = perms[int(pick.integers(preset.permutations))]
                cells.append((bgs[j % len(bgs)], p, p.index(k)))
        cells.sort(key=lambda c: scene.BACKGROUNDS.index(c[0]))
    specs = []
    for i, (bg, p, slot) in enumerate(cells):
        grtj = rec.kind == "grtj"
        specs.append(
            TrialSpec(
                split=name,
                index=i,
                kind=rec.kind,
                background=bg,
                permutation=p,
                target_slot=slot,
                undefined=rec.undefined,
                allow_f=rec.allow_f,
                artifact_rate=rec.artifact_rate,
                seat=i % N_SEATS if grtj else -1,
                orientation=GRASP_ORIENTATIONS[(i // N_SEATS) % 2] if grtj else "",
            )
        )
    return specs


def splits_for(preset: Preset) -> list[str]:
    return [s for s in ALL_SPLITS if preset.grtj or recipe(s).kind == "sytj"]


def _code(name: str) -> int:
    return zlib.crc32(name.encode())


def trial_rng(seed: int, spec: TrialSpec) -> np.random.Generator:
    return np.random.default_rng([seed, _code(spec.split), spec.index])


def make_trajectory(
    spec: TrialSpec, rng: np.random.Generator, layout: Layout, fps: float
) -> Trajectory:
    if spec.kind == "grtj":
        return human_trial(
            spec.target_slot,
            rng,
            seat=spec.seat,
            orientation=spec.orientation,
            layout=layout,
            fps=fps,
        )
    return synthetic_trial(spec.target_slot, rng, allow_f=spec.allow_f, layout=layout, fps=fps)


# --------------------------------------------------------------------------- rendering


def render_trial(
    world: WorldLike,
    spec: TrialSpec,
    traj: Trajectory,
    rng: np.random.Generator,
    layout: Layout,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Render every frame of ``traj`` with its artifacts; returns frames and label columns."""
    world.configure(spec.background, spec.permutation, spec.undefined)
    n = len(traj)
    artifacts = draw_artifacts(n, spec.artifact_rate, rng)
    classes = scene.slot_classes(spec.permutation, undefined=spec.undefined)
    obj = scene.scene_objects(spec.permutation, undefined=spec.undefined)[spec.target_slot]
    centre = scene.slot_positions()[spec.target_slot] + np.array([0.0, 0.0, obj.height / 2.0])
    distance = np.linalg.norm(traj.position - centre[None, :], axis=1)
    frames: np.ndarray | None = None
    for i in range(n):
        pos, fwd, roll = traj.position[i], traj.forward[i], float(traj.roll_deg[i])
        world.set_forearm_pose(pos, fwd, roll)
        img = np.asarray(world.render())
        kind = str(artifacts[i])
        if kind != "none":

            def rerender(d: np.ndarray, pos: np.ndarray = pos, roll: float = roll) -> np.ndarray:
                world.set_forearm_pose(pos, d, roll)
                return np.asarray(world.render())

            ctx = FrameContext(
                forward=fwd,
                velocity=traj.velocity[i],
                roll_deg=roll,
                distance=float(distance[i]),
                fps=traj.fps,
                fovy_deg=layout.fovy_deg,
                render=rerender,
            )
            img = apply_artifact(kind, img, rng, ctx)
        if frames is None:
            frames = np.empty((n, *img.shape), dtype=np.uint8)
        frames[i] = img
    assert frames is not None
    cls = classes[spec.target_slot]
    if spec.kind == "grtj":
        path = f"seat{spec.seat}-{spec.orientation}"
    else:
        path = str(traj.meta.get("path", ""))
    vel = traj.velocity.astype(np.float32)
    labels: dict[str, np.ndarray] = {
        "trial": np.full(n, spec.index, dtype=np.int32),
        "step": np.arange(n, dtype=np.int32),
        "time": traj.t.astype(np.float32),
        "target": np.full(n, cls if cls >= 0 else -1, dtype=np.int16),
        "target_name": np.full(n, obj.name, dtype="<U16"),
        "target_defined": np.full(n, cls >= 0, dtype=bool),
        "target_slot": np.full(n, spec.target_slot, dtype=np.int8),
        "segment": traj.segment.astype("<U1"),
        "evident": traj.evident.astype(bool),
        "distance": distance.astype(np.float32),
        "vel_x": vel[:, 0],
        "vel_y": vel[:, 1],
        "vel_z": vel[:, 2],
        "speed": np.linalg.norm(vel, axis=1).astype(np.float32),
        "background": np.full(n, spec.background, dtype="<U8"),
        "permutation": np.full(n, "".join(str(c) for c in spec.permutation), dtype="<U4"),
        "undefined": np.full(n, spec.undefined, dtype=bool),
        "artifact": artifacts.astype("<U12"),
        "kind": np.full(n, spec.kind, dtype="<U4"),
        "path": np.full(n, path, dtype="<U20"),
        "cam_x": traj.position[:, 0].astype(np.float32),
        "cam_y": traj.position[:, 1].astype(np.float32),
        "cam_z": traj.position[:, 2].astype(np.float32),
        "fwd_x": traj.forward[:, 0].astype(np.float32),
        "fwd_y": traj.forward[:, 1].astype(np.float32),
        "fwd_z": traj.forward[:, 2].astype(np.float32),
        "roll": traj.roll_deg.astype(np.float32),
    }
    return frames, labels


# --------------------------------------------------------------------------- storage


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return bytes(buf.tobytes())


def decode_jpeg(data: np.ndarray) -> np.ndarray:
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("corrupt JPEG frame in dataset shard")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def encode_frames(frames: np.ndarray, storage: str, quality: int) -> list[bytes] | np.ndarray:
    """Frames as stored: a list of JPEG byte strings, or the raw array."""
    if storage == "jpeg":
        return [encode_jpeg(f, quality) for f in frames]
    return frames


class _ShardWriter:
    """Collects frames into shards of at most ``shard_frames`` and hashes their payload."""

    def __init__(self, folder: Path, storage: str, shard_frames: int, quality: int) -> None:
        if storage not in ("jpeg", "raw"):
            raise ValueError(f"storage must be 'jpeg' or 'raw'; got {storage!r}")
        self.folder, self.storage = folder, storage
        self.shard_frames, self.quality = shard_frames, quality
        self.hash = hashlib.sha256()
        self.shards: list[dict[str, Any]] = []
        self._buf: list[Any] = []
        self.bytes_written = 0

    def add(self, payload: Sequence[bytes] | np.ndarray) -> None:
        """Add encoded frames (see :func:`encode_frames`)."""
        for f in payload:
            if self.storage == "jpeg":
                assert isinstance(f, bytes)
                self.hash.update(f)
            else:
                self.hash.update(np.ascontiguousarray(f).tobytes())
            self._buf.append(f)
            if len(self._buf) >= self.shard_frames:
                self._flush()

    def _flush(self) -> None:
        if not self._buf:
            return
        name = f"frames-{len(self.shards):05d}"
        if self.storage == "jpeg":
            sizes = np.array([len(b) for b in self._buf], dtype=np.int64)
            offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
            data = np.frombuffer(b"".join(self._buf), dtype=np.uint8)
            name += ".npz"
            np.savez(self.folder / name, data=data, offsets=offsets)
        else:
            name += ".npy"
            np.save(self.folder / name, np.stack(self._buf))
        self.bytes_written += (self.folder / name).stat().st_size
        self.shards.append({"file": name, "frames": len(self._buf)})
        self._buf = []

    def close(self) -> list[dict[str, Any]]:
        self._flush()
        return self.shards


def _hash_labels(h: Any, labels: dict[str, np.ndarray]) -> None:
    for key in sorted(labels):
        a = np.ascontiguousarray(labels[key])
        h.update(key.encode())
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())


# --------------------------------------------------------------------------- rendering trials

_WORKER: dict[str, Any] = {}


def _render_encoded(
    world: WorldLike, spec: TrialSpec, seed: int, preset: Preset, layout: Layout
) -> tuple[list[bytes] | np.ndarray, dict[str, np.ndarray]]:
    rng = trial_rng(seed, spec)
    traj = make_trajectory(spec, rng, layout, preset.fps)
    frames, labels = render_trial(world, spec, traj, rng, layout)
    return encode_frames(frames, preset.storage, preset.jpeg_quality), labels


def _worker_init(factory: WorldFactory, preset: Preset, layout: Layout) -> None:
    _WORKER["world"] = factory(preset.size)
    _WORKER["preset"], _WORKER["layout"] = preset, layout


def _worker_trial(
    job: tuple[TrialSpec, int],
) -> tuple[list[bytes] | np.ndarray, dict[str, np.ndarray]]:
    spec, seed = job
    return _render_encoded(_WORKER["world"], spec, seed, _WORKER["preset"], _WORKER["layout"])


class _Renderer:
    """Renders trials in order, in this process or in a pool of worker processes.

    The world (or the pool) is created on first use, so a run that only skips
    complete splits renders nothing.
    """

    def __init__(self, factory: WorldFactory, preset: Preset, layout: Layout, workers: int) -> None:
        self.factory, self.preset, self.layout, self.workers = factory, preset, layout, workers
        self._world: WorldLike | None = None
        self._pool: Any = None

    def trials(
        self, specs: Sequence[TrialSpec], seed: int
    ) -> Iterator[tuple[list[bytes] | np.ndarray, dict[str, np.ndarray]]]:
        if self.workers == 1:
            if self._world is None:
                self._world = self.factory(self.preset.size)
            for spec in specs:
                yield _render_encoded(self._world, spec, seed, self.preset, self.layout)
            return
        if self._pool is None:
            import multiprocessing as mp

            self._pool = mp.get_context("spawn").Pool(
                self.workers,
                initializer=_worker_init,
                initargs=(self.factory, self.preset, self.layout),
            )
        yield from self._pool.imap(_worker_trial, [(s, seed) for s in specs], chunksize=1)

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


# --------------------------------------------------------------------------- generating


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


def read_manifest(root: Path | str) -> dict[str, Any]:
    """The manifest of the dataset in ``root``; UserError when there is none."""
    path = Path(root) / MANIFEST
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"no dataset in {root}: {MANIFEST} is missing") from None
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"cannot read {path}: {e}") from None
    return data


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


# --------------------------------------------------------------------------- reading


class FrameStore:
    """Lazy, indexable access to the frames of a split (uint8 H×W×3 each)."""

    def __init__(self, folder: Path, shards: list[dict[str, Any]], storage: str) -> None:
        self.folder, self.storage = folder, storage
        self._files = [str(s["file"]) for s in shards]
        counts = [int(s["frames"]) for s in shards]
        self._starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self._cache: dict[int, Any] = {}

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _shard(self, k: int) -> Any:
        got = self._cache.get(k)
        if got is None:
            path = self.folder / self._files[k]
            if self.storage == "raw":
                got = np.load(path, mmap_mode="r")
            else:
                with np.load(path) as z:
                    got = (z["data"], z["offsets"])
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = got
        return got

    def _one(self, i: int) -> np.ndarray:
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range for {n} frames")
        k = int(np.searchsorted(self._starts, i, side="right") - 1)
        j = i - int(self._starts[k])
        sh = self._shard(k)
        if self.storage == "raw":
            return np.asarray(sh[j])
        data, offsets = sh
        return decode_jpeg(data[offsets[j] : offsets[j + 1]])

    def __getitem__(self, index: int | slice | Sequence[int] | np.ndarray) -> np.ndarray:
        if isinstance(index, int | np.integer):
            return self._one(int(index))
        if isinstance(index, slice):
            start, stop, step = index.indices(len(self))
            if self.storage == "raw" and step == 1 and stop > start:
                return self._raw_range(start, stop)
            idx: Sequence[int] | np.ndarray = range(start, stop, step)
        else:
            idx = index
        items = [self._one(int(i)) for i in idx]
        if not items:
            return np.empty((0, 0, 0, 3), dtype=np.uint8)
        return np.stack(items)

    def _raw_range(self, start: int, stop: int) -> np.ndarray:
        """Frames start..stop-1 of raw shards, copied shard slice by shard slice."""
        parts = []
        k = int(np.searchsorted(self._starts, start, side="right") - 1)
        while start < stop:
            base, end = int(self._starts[k]), int(self._starts[k + 1])
            hi = min(stop, end)
            parts.append(np.asarray(self._shard(k)[start - base : hi - base]))
            start, k = hi, k + 1
        return np.concatenate(parts) if len(parts) > 1 else np.array(parts[0])

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self._one(i)

    def iter_batches(
        self, batch: int, indices: Sequence[int] | np.ndarray | None = None
    ) -> Iterator[np.ndarray]:
        """Stacks of up to ``batch`` frames, in order (all frames or the given indices)."""
        if batch < 1:
            raise ValueError("batch must be >= 1")
        if indices is None:
            for s in range(0, len(self), batch):
                yield self[s : min(s + batch, len(self))]
            return
        idx = np.asarray(indices)
        for s in range(0, len(idx), batch):
            yield self[idx[s : s + batch]]


@dataclass
class Split:
    """One split: frames, the label table (column name → array) and its ``split.json``."""

    name: str
    root: Path
    info: dict[str, Any]
    frames: FrameStore
    labels: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.frames)

    def trials(self) -> Iterator[tuple[int, slice]]:
        """(trial index, frame range) per trial, in time order."""
        trial = self.labels["trial"]
        if len(trial) == 0:
            return
        cuts = np.flatnonzero(np.diff(trial)) + 1
        starts = np.concatenate([[0], cuts])
        stops = np.concatenate([cuts, [len(trial)]])
        for a, b in zip(starts, stops, strict=True):
            yield int(trial[a]), slice(int(a), int(b))


def load_split(root: Path | str, name: str) -> Split:
    """Open split ``name`` of the dataset in ``root``; UserError when it is missing."""
    folder = Path(root) / name
    info_path = folder / SPLIT_INFO
    if not info_path.is_file():
        raise UserError(
            f"split {name!r} is not in {root} (or is incomplete); generate it with "
            f"`grasp sim dataset --out {root} --splits {name}`"
        )
    info: dict[str, Any] = json.loads(info_path.read_text())
    with np.load(folder / LABELS) as z:
        labels = {k: z[k] for k in z.files}
    frames = FrameStore(folder, info["shards"], info["storage"])
    return Split(name=name, root=Path(root), info=info, frames=frames, labels=labels)


# --------------------------------------------------------------------------- CLI


def add_parser(subparsers: Any, formatter: type[argparse.HelpFormatter] | None = None) -> None:
    """Add ``dataset`` to the ``grasp sim`` subcommands."""
    if formatter is None:
        from core.cliargs import HelpFormatter

        formatter = HelpFormatter
    p = subparsers.add_parser(
        "dataset",
        help="render the training/validation/test datasets",
        formatter_class=formatter,
        description=(
            "Render the SyTj, GrTj and InSf splits of the paper (Section IV-B) into DIR.\n"
            "A split is written atomically; re-running with the same settings resumes.\n\n"
            "examples:\n"
            "  grasp sim dataset --preset tiny --out data/tiny\n"
            "  grasp sim dataset --preset quick --out data/quick --seed 1 --size 112\n"
            "  grasp sim dataset --preset paper --out data/paper --splits train,val,clean\n"
            "  grasp sim dataset --preset paper --out data/paper --workers 2\n"
            "  grasp sim dataset --preset tiny --out data/tiny --overwrite\n"
        ),
    )
    p.add_argument("--preset", default="quick", help=f"one of: {', '.join(PRESETS)}")
    p.add_argument(
        "--out", required=True, type=Path, default=argparse.SUPPRESS, help="output folder"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same data)")
    p.add_argument(
        "--size",
        type=int,
        default=argparse.SUPPRESS,
        help="image side in pixels (default: the preset's, 224 for paper)",
    )
    p.add_argument(
        "--splits",
        default=argparse.SUPPRESS,
        help=f"comma-separated subset of: {', '.join(ALL_SPLITS)} (default: all)",
    )
    p.add_argument(
        "--workers", type=int, default=1, help="render in this many processes (same data)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_dataset)


def _cmd_dataset(args: argparse.Namespace) -> int:
    preset = get_preset(args.preset, size=getattr(args, "size", None))
    splits = None
    text = getattr(args, "splits", None)
    if text is not None:
        splits = [s.strip() for s in str(text).split(",") if s.strip()]
        if not splits:
            raise UserError("--splits needs at least one split name")
    manifest = generate(
        args.out,
        preset,
        seed=args.seed,
        splits=splits,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        workers=args.workers,
    )
    for name, s in manifest["splits"].items():
        print(f"{name:12s} {s['trials']:6d} trials {s['frames']:8d} frames  {s['hash'][:12]}")
    print(f"dataset written to {args.out}")
    return 0
