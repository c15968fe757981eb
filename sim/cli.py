"""``grasp sim ...``: look at the simulated world (render, bench, view) and build datasets.

Each subcommand is a function ``add_xxx(subparsers)`` that adds one parser and sets
``func``; :data:`SUBCOMMANDS` lists them as ``"module:function"`` (imported when the
parser is built). Adding a subcommand is one such function plus one line here.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.cliargs import Commands, HelpFormatter, add_seed
from core.errors import UserError
from sim.names import BACKGROUNDS, HELDOUT_BACKGROUND

if TYPE_CHECKING:
    import numpy as np

log = logging.getLogger(__name__)

#: The ``grasp sim`` subcommands, in --help order.
SUBCOMMANDS: tuple[str, ...] = (
    "sim.cli:add_render",
    "sim.cli:add_bench",
    "sim.cli:add_view",
    "sim.cli:add_wide",
    "sim.cli_dataset:add_parser",
)

#: Colours of the slots in a ``--segmentation`` image (RGB); background is black.
SEGMENTATION_COLOURS: tuple[tuple[int, int, int], ...] = (
    (230, 60, 50),
    (60, 110, 230),
    (240, 200, 40),
    (60, 190, 80),
    (0, 0, 0),
)


def register(commands: Commands) -> None:
    sub = commands.add_group(
        "sim",
        dest="sim_command",
        help="the simulated world: render a view, benchmark, 3-D viewer, datasets",
        description=(
            "The MuJoCo simulation of the room, table, targets and prosthetic arm.\n\n"
            "examples:\n"
            "  grasp sim render --out view.png --background bg2 --permutation 3,1,0,2\n"
            "  grasp sim bench --frames 300\n"
            "  grasp sim view --port 8081\n"
        ),
    )
    for entry in SUBCOMMANDS:
        module, func = entry.split(":")
        add: Callable[[Any], None] = getattr(importlib.import_module(module), func)
        add(sub)


# --------------------------------------------------------------------------- parsing


def parse_vector(text: str, name: str) -> np.ndarray:
    """``"x,y,z"`` → array(3); UserError naming the option otherwise."""
    import numpy as np

    try:
        v = np.array([float(t) for t in text.split(",")], dtype=np.float64)
    except ValueError:
        raise UserError(f"{name} must be three comma-separated numbers like 0,-0.7,1.1") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise UserError(f"{name} must be three comma-separated numbers like 0,-0.7,1.1")
    return v


def parse_permutation(text: str) -> tuple[int, int, int, int]:
    """``"3,1,0,2"`` (target per slot) or an index ``0``..``23`` into the fixed order."""
    from sim import scene as S

    perms = S.permutations()
    t = text.strip()
    if t.isdigit() and "," not in t:
        i = int(t)
        if 0 <= i < len(perms):
            return perms[i]
    else:
        try:
            p = tuple(int(x) for x in t.split(","))
        except ValueError:
            p = ()
        for q in perms:
            if p == q:
                return q
    raise UserError(
        f"unknown permutation {text!r}; give four target indices per slot like 3,1,0,2 "
        f"(an ordering of 0,1,2,3) or an index 0..{len(perms) - 1}"
    )


def check_background(name: str) -> str:
    if name not in BACKGROUNDS:
        raise UserError(
            f"unknown background {name!r}; choose one of {', '.join(BACKGROUNDS)} "
            f"({HELDOUT_BACKGROUND} is the held-out one)"
        )
    return name


def check_size(n: int) -> int:
    if not 16 <= n <= 2048:
        raise UserError(f"--size must be between 16 and 2048 pixels, got {n}")
    return n


def check_writable_file(out: Path, suffix: str = ".png") -> Path:
    """UserError unless ``out`` ends in ``suffix`` and its folder exists and is writable."""
    out = Path(out)
    if out.is_dir():
        raise UserError(f"--out {out} is a folder; give a file name")
    if out.suffix.lower() != suffix:
        raise UserError(f"--out must be a {suffix} file name, got {out}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"cannot write {out}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise UserError(f"cannot write {out}: permission denied")
    return out


def segmentation_image(seg: np.ndarray) -> np.ndarray:
    """Colour-code a slot segmentation (−1 → black)."""
    import numpy as np

    idx = np.where(seg < 0, len(SEGMENTATION_COLOURS) - 1, seg)
    return np.array(SEGMENTATION_COLOURS, dtype=np.uint8)[idx]


def default_view() -> tuple[np.ndarray, np.ndarray]:
    """The user's middle seat, looking at the middle of the slot row."""
    import numpy as np

    from sim import scene as S

    pos = np.array(S.SEATS[1], dtype=np.float64)
    aim = np.array([0.0, S.SLOT_Y, S.TABLE_TOP_Z + 0.06])
    return pos, aim - pos


# --------------------------------------------------------------------------- render


def add_render(sub: Any) -> None:
    p = sub.add_parser(
        "render",
        help="render one forearm-camera view to a PNG",
        formatter_class=HelpFormatter,
        description=(
            "Render one view of the world from the forearm camera (or the overview camera).\n"
            "Without --position/--forward the camera sits at the user's middle seat looking\n"
            "at the slot row.\n\n"
            "examples:\n"
            "  grasp sim render --out view.png\n"
            "  grasp sim render --out ufbg.png --background bg4 --permutation 23\n"
            "  grasp sim render --out udtg.png --undefined --position 0,-0.35,0.95 "
            "--forward 0.2,1,-0.5\n"
            "  grasp sim render --out seg.png --segmentation --size 448\n"
            "  grasp sim render --out room.png --camera overview --size 640\n"
        ),
    )
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--background", default="bg0", help=f"one of {', '.join(BACKGROUNDS)}")
    p.add_argument(
        "--permutation",
        default="0,1,2,3",
        help="target index per slot (e.g. 3,1,0,2) or an index 0..23 into the fixed order",
    )
    p.add_argument("--undefined", action="store_true", help="UdTg scene (two undefined targets)")
    p.add_argument("--size", type=int, default=224, help="image side in pixels")
    p.add_argument("--position", default=None, help="camera position x,y,z in metres")
    p.add_argument("--forward", default=None, help="viewing direction x,y,z")
    p.add_argument("--roll", type=float, default=0.0, help="forearm roll in degrees")
    p.add_argument(
        "--camera", choices=("forearm", "overview"), default="forearm", help="which camera"
    )
    p.add_argument(
        "--segmentation", action="store_true", help="write the slot segmentation instead"
    )
    p.add_argument("--shadows", action="store_true", help="render shadows")
    p.add_argument("--reflections", action="store_true", help="render floor reflections")
    p.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from core.atomic import write_bytes_atomic
    from sim import scene as S
    from sim.world import World

    out = check_writable_file(args.out)
    bg = check_background(args.background)
    perm = parse_permutation(args.permutation)
    size = check_size(args.size)
    pos, fwd = default_view()
    if args.position is not None:
        pos = parse_vector(args.position, "--position")
        if args.forward is None:
            fwd = np.array([0.0, S.SLOT_Y, S.TABLE_TOP_Z + 0.06]) - pos
    if args.forward is not None:
        fwd = parse_vector(args.forward, "--forward")
    if np.linalg.norm(fwd) < 1e-9:
        raise UserError("--forward must not be the zero vector")
    with World(
        bg,
        perm,
        undefined=args.undefined,
        width=size,
        height=size,
        shadows=args.shadows,
        reflections=args.reflections,
    ) as w:
        w.set_forearm_pose(pos, fwd, args.roll)
        if args.segmentation:
            img = segmentation_image(w.render_segmentation(args.camera))
        else:
            img = w.render(args.camera)
        fractions = [w.target_pixel_fraction(s) for s in range(S.N_SLOTS)]
        names = [o.name for o in w.objects]
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise UserError(f"could not encode {out}")
    try:
        write_bytes_atomic(out, bytes(buf))
    except OSError as e:
        raise UserError(f"cannot write {out}: {e.strerror}") from e
    slots = ", ".join(f"{n} {f:.1%}" for n, f in zip(names, fractions, strict=True))
    print(f"wrote {out} ({size}x{size}, {bg}, permutation {','.join(map(str, perm))}): {slots}")
    return 0


# --------------------------------------------------------------------------- bench


def bench_poses(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` camera poses of straight reaches from the seats to random slots."""
    import numpy as np

    from sim import scene as S
    from sim.viewer import straight_approach

    rng = np.random.default_rng(seed)
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    while len(poses) < n:
        traj = straight_approach(int(rng.integers(S.N_SLOTS)), seat=int(rng.integers(3)))
        poses.extend(zip(traj.position, traj.forward, strict=True))
    return poses[:n]


def run_bench(
    frames: int = 300,
    size: int = 224,
    *,
    repeats: int = 5,
    shadows: bool = False,
    reflections: bool = False,
    antialias: bool = False,
    background: str = "bg0",
    progress: bool = False,
) -> dict[str, Any]:
    """Measure frames per second; returns the median and all runs (plus set-up costs)."""
    from tqdm import tqdm

    from sim import scene as S
    from sim.world import World

    t0 = time.perf_counter()
    w = World(
        background,
        width=size,
        height=size,
        shadows=shadows,
        reflections=reflections,
        antialias=antialias,
    )
    construct_s = time.perf_counter() - t0
    try:
        poses = bench_poses(frames)
        w.set_forearm_pose(*poses[0])
        w.render()  # warm-up: first frame uploads textures
        runs = []
        cpu_runs = []
        seg_runs = []
        bar = tqdm(total=repeats * frames, desc="rendering", unit="frame", disable=not progress)
        for _ in range(repeats):
            t = time.perf_counter()
            c = time.process_time()
            for pos, fwd in poses:
                w.set_forearm_pose(pos, fwd)
                w.render()
            runs.append(frames / (time.perf_counter() - t))
            cpu_runs.append(frames / max(time.process_time() - c, 1e-9))
            bar.update(frames)
        bar.close()
        for _ in range(max(1, repeats // 2)):
            t = time.perf_counter()
            for pos, fwd in poses[: max(1, frames // 3)]:
                w.set_forearm_pose(pos, fwd)
                w.render_segmentation()
            seg_runs.append(max(1, frames // 3) / (time.perf_counter() - t))
        perms = S.permutations()
        t = time.perf_counter()
        for i in range(200):
            w.configure(BACKGROUNDS[i % 5], perms[i % 24], bool(i % 2))
        configure_ms = (time.perf_counter() - t) / 200 * 1e3
    finally:
        w.close()
    return {
        "fps": statistics.median(runs),
        "fps_runs": runs,
        # Frames per second of CPU time used by this process (all its threads): what
        # the renderer needs, independent of other processes competing for the CPU.
        "cpu_fps": statistics.median(cpu_runs),
        "segmentation_fps": statistics.median(seg_runs),
        "frames": frames,
        "repeats": repeats,
        "size": size,
        "shadows": shadows,
        "reflections": reflections,
        "antialias": antialias,
        "background": background,
        "world_construct_s": construct_s,
        "configure_ms": configure_ms,
        "cpu_count": os.cpu_count(),
        # Other processes competing for the CPU change the result: record the load.
        "loadavg_1min": os.getloadavg()[0],
    }


def add_bench(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help="rendered frames per second of the full scene",
        formatter_class=HelpFormatter,
        description=(
            "Render the full scene from camera poses along straight reaches and print the\n"
            "median frames per second over several runs (and segmentation fps, the cost of\n"
            "building a World and of switching scenes).\n\n"
            "examples:\n"
            "  grasp sim bench\n"
            "  grasp sim bench --frames 500 --size 224 --json\n"
            "  grasp sim bench --shadows --reflections\n"
        ),
    )
    p.add_argument("--frames", type=int, default=300, help="frames per run")
    p.add_argument("--repeats", type=int, default=5, help="runs (the median is reported)")
    p.add_argument("--size", type=int, default=224, help="image side in pixels")
    p.add_argument("--background", default="bg0", help=f"one of {', '.join(BACKGROUNDS)}")
    p.add_argument("--shadows", action="store_true", help="render shadows")
    p.add_argument("--reflections", action="store_true", help="render floor reflections")
    p.add_argument("--antialias", action="store_true", help="4x multisampling")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if not 1 <= args.frames <= 100_000:
        raise UserError("--frames must be between 1 and 100000")
    if not 1 <= args.repeats <= 100:
        raise UserError("--repeats must be between 1 and 100")
    res = run_bench(
        args.frames,
        check_size(args.size),
        repeats=args.repeats,
        shadows=args.shadows,
        reflections=args.reflections,
        antialias=args.antialias,
        background=check_background(args.background),
        progress=not args.json,
    )
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        opts = [k for k in ("shadows", "reflections", "antialias") if res[k]] or ["plain"]
        print(
            f"{res['fps']:.0f} frames/s at {res['size']}x{res['size']} "
            f"({'+'.join(opts)}; median of {res['repeats']} runs of {res['frames']} frames: "
            f"{', '.join(f'{r:.0f}' for r in res['fps_runs'])})"
        )
        print(f"{res['cpu_fps']:.0f} frames per CPU-second used by the renderer")
        print(
            f"segmentation: {res['segmentation_fps']:.0f} frames/s "
            f"(load average {res['loadavg_1min']:.1f} on {res['cpu_count']} CPUs)"
        )
        print(
            f"World(): {res['world_construct_s'] * 1e3:.0f} ms; "
            f"configure(): {res['configure_ms']:.3f} ms"
        )
    return 0


# --------------------------------------------------------------------------- wide


def add_wide(sub: Any) -> None:
    p = sub.add_parser(
        "wide",
        help="contact sheet of the wide pretraining distribution",
        formatter_class=HelpFormatter,
        description=(
            "Sample images of the wide distribution used to pretrain the backbone\n"
            "(sim.wide.sample_wide) and write them as one contact-sheet PNG; prints the\n"
            "label of each image, row by row.\n\n"
            "examples:\n"
            "  grasp sim wide --out wide.png\n"
            "  grasp sim wide --out wide.png --n 64 --seed 3 --size 128\n"
        ),
    )
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--n", type=int, default=16, help="number of images")
    add_seed(p, help="random seed")
    p.add_argument("--size", type=int, default=128, help="image side in pixels")
    p.set_defaults(func=cmd_wide)


def cmd_wide(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from core.atomic import write_bytes_atomic
    from sim.wide import sample_wide

    out = check_writable_file(args.out)
    size = check_size(args.size)
    if not 1 <= args.n <= 1024:
        raise UserError("--n must be between 1 and 1024")
    images, labels, names = sample_wide(args.n, args.seed, size, progress=True)
    cols = int(np.ceil(np.sqrt(args.n)))
    rows = int(np.ceil(args.n / cols))
    sheet = np.zeros((rows * size, cols * size, 3), dtype=np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        sheet[r * size : (r + 1) * size, c * size : (c + 1) * size] = img
    ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:
        raise UserError(f"could not encode {out}")
    try:
        write_bytes_atomic(out, bytes(buf))
    except OSError as e:
        raise UserError(f"cannot write {out}: {e.strerror}") from e
    for r in range(rows):
        print(" ".join(f"{names[int(x)]:>9s}" for x in labels[r * cols : (r + 1) * cols]))
    print(f"wrote {out} ({args.n} images, {rows}x{cols})")
    return 0


# --------------------------------------------------------------------------- view


def add_view(sub: Any) -> None:
    p = sub.add_parser(
        "view",
        help="3-D viewer (Viser) of the scene playing a reach",
        formatter_class=HelpFormatter,
        description=(
            "Serve a Viser 3-D view of the scene (table, objects, arm, camera frustum) that\n"
            "plays reaching trajectories towards the targets, with the forearm camera's image.\n"
            "Open the printed URL in a browser; Ctrl-C stops it. Works offline.\n\n"
            "examples:\n"
            "  grasp sim view\n"
            "  grasp sim view --port 8081 --background bg4 --permutation 3,2,1,0\n"
            "  grasp sim view --undefined --trajectory line --loops 1\n"
        ),
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=8080, help="port")
    p.add_argument("--background", default="bg0", help=f"one of {', '.join(BACKGROUNDS)}")
    p.add_argument("--permutation", default="0,1,2,3", help="target index per slot or 0..23")
    p.add_argument("--undefined", action="store_true", help="UdTg scene")
    p.add_argument(
        "--trajectory",
        choices=("synthetic", "line"),
        default="synthetic",
        help="synthetic segmented reaches (sim.trajectories) or straight lines",
    )
    p.add_argument("--loops", type=int, default=0, help="reaches to play (0 = until Ctrl-C)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--image-size", type=int, default=160, help="camera image side in pixels")
    p.set_defaults(func=cmd_view)


def cmd_view(args: argparse.Namespace) -> int:
    from sim.viewer import ViewerOptions, run_viewer

    if not 1 <= args.port <= 65535:
        raise UserError(f"--port must be 1..65535, got {args.port}")
    if not 0.05 <= args.speed <= 20:
        raise UserError("--speed must be between 0.05 and 20")
    if args.loops < 0:
        raise UserError("--loops must be 0 (forever) or more")
    opts = ViewerOptions(
        host=args.host,
        port=args.port,
        background=check_background(args.background),
        permutation=parse_permutation(args.permutation),
        undefined=args.undefined,
        trajectory=args.trajectory,
        loops=args.loops,
        speed=args.speed,
        image_size=check_size(args.image_size),
    )
    run_viewer(opts)
    return 0
