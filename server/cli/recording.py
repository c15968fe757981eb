"""``grasp recording info|repair``, ``grasp replay`` (docs/recording.md) and ``grasp dataset
from-recordings`` (docs/recognition.md)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from core.cliargs import Commands, HelpFormatter, add_seed
from core.errors import UserError

log = logging.getLogger(__name__)


def cmd_info(args: argparse.Namespace) -> int:
    from server.recording.reader import summary

    s = summary(args.file)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    rate = s["bytes"] / s["seconds"] if s["seconds"] > 0 else float("nan")
    print(
        f"{s['file']}: {s['messages']} messages over {s['seconds']:.1f} s, {s['bytes']} bytes "
        f"({rate / 1e3:.1f} kB/s){'' if s['complete'] else ', NOT closed (repair it)'}"
    )
    for topic, t in sorted(s["topics"].items()):
        print(f"  {topic:<12} {t['schema']:<28} {t['messages']:>7}")
    return 0


def cmd_repair(args: argparse.Namespace) -> int:
    from server.recording.reader import is_complete, repair

    if is_complete(args.file) and not args.force:
        print(f"{args.file} is complete; nothing to repair (--force rewrites it anyway)")
        return 0
    out, kept = repair(args.file, args.out)
    print(f"wrote {out} with a summary: {kept} messages")
    if args.out is None:
        print(f"the original is kept as {args.file}.broken")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from server.recording.replay import format_report, replay, write_report

    if args.serve:
        if args.run is not None or args.calibrator is not None:
            raise UserError("--serve plays the recording as it is; leave out --run/--calibrator")
        from server.recording.serve import serve_playback
        from server.settings import load_config

        overrides = {"host": args.host, "port": args.port, "database_url": args.database_url}
        config = load_config(None, {k: v for k, v in overrides.items() if v is not None})
        return serve_playback(args.file, config, speed=args.speed)
    if args.run is not None and args.calibrator is not None:
        raise UserError(
            "--calibrator replays only the calibration of the recorded estimates; "
            "leave out --run (or replay the whole recognizer with --run alone)"
        )
    if args.run is None and args.calibrator is None:
        raise UserError(
            "give the recognizer to replay with (--run models/checkpoints/bgru), a calibrator "
            "(--calibrator RUN) or --serve"
        )
    r = replay(
        args.file,
        args.run,
        calibrator=args.calibrator,
        seed=args.seed,
        threshold=args.threshold,
        dwell_frames=args.dwell_frames,
        hysteresis=args.hysteresis,
        progress=True,
    )
    print(format_report(r))
    out = args.out or Path(args.file).with_name(
        Path(args.file).stem + f"-replay-{r['replay_model']}"
    )
    js, cs = write_report(r, out)
    print(f"comparison: {js}, p̂ traces: {cs}")
    return 0


def cmd_from_recordings(args: argparse.Namespace) -> int:
    from server.recording.dataset import GraspRule, format_counts, from_recordings

    sources = [s.strip() for s in str(args.sources).split(",") if s.strip()]
    manifest = from_recordings(
        args.files,
        args.out,
        rule=GraspRule(
            window_s=args.grasp_window,
            max_offset_deg=args.grasp_tolerance,
            min_margin_deg=args.grasp_margin,
        ),
        sources=sources,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    print(format_counts(manifest))
    total = sum(s["frames"] for s in manifest["splits"].values())
    if total == 0:
        raise UserError(
            "no frame of these recordings has a trustworthy label: record scripted reaches "
            "(the console's scripted run), a study session, or grasps with the gripper"
        )
    print(f"dataset written to {args.out} (one split per recording)")
    return 0


def _register_dataset(sub: Commands) -> None:
    dsub = sub.add_group(
        "dataset",
        dest="dataset_command",
        help="labelled datasets from the console's recordings",
        description=(
            "Datasets made from recordings (rendered ones: grasp sim dataset).\n\n"
            "example:\n  grasp dataset from-recordings data/recordings/*.mcap --out data/lab\n"
        ),
    )
    p = dsub.add_parser(
        "from-recordings",
        help="camera frames of recordings, labelled from the recordings themselves",
        description=(
            "Turn recordings into a dataset that grasp adapt, grasp train and grasp\n"
            "evaluate read: one split per recording, its camera frames as recorded, each\n"
            "labelled from the recording itself, by the first source that applies:\n"
            "  reach  the target of a scripted or demo reach (/reach)\n"
            "  study  a study session's known target (the protocol's current action)\n"
            "  grasp  the gripper closing: the class whose grasp angle is nearest the\n"
            "         wrist's, for the frames of the --grasp-window seconds before; refused\n"
            "         when the wrist is more than --grasp-tolerance degrees from every\n"
            "         grasp angle or two classes are within --grasp-margin of each other\n"
            "Every frame keeps its provenance (file, channel, log time, label source);\n"
            "frames without a trustworthy label are left out and counted.\n\n"
            "examples:\n"
            "  grasp dataset from-recordings data/recordings/run-*.mcap --out data/lab\n"
            "  grasp dataset from-recordings session-3.mcap --out data/s3 --sources study,grasp\n"
        ),
    )
    p.add_argument("files", type=Path, nargs="+", metavar="FILE", help="MCAP recordings")
    p.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    p.add_argument(
        "--sources",
        default="reach,study,grasp",
        help="label sources to use, in order of trust (default: reach,study,grasp)",
    )
    p.add_argument(
        "--grasp-window", type=float, default=2.0, help="seconds before a grasp it labels"
    )
    p.add_argument(
        "--grasp-tolerance",
        type=float,
        default=15.0,
        help="most degrees between the wrist and the grasp angle it names",
    )
    p.add_argument(
        "--grasp-margin",
        type=float,
        default=10.0,
        help="least extra degrees to the second-nearest grasp angle",
    )
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_from_recordings)


def register(sub: Commands) -> None:
    fmt = HelpFormatter
    _register_dataset(sub)
    rsub = sub.add_group(
        "recording",
        dest="recording_command",
        help="inspect and repair MCAP recordings",
        formatter_class=fmt,
        description=(
            "MCAP recordings of console runs (docs/recording.md).\n\n"
            "examples:\n"
            "  grasp recording info data/recordings/session-3-20261215T101500Z.mcap\n"
            "  grasp recording repair run-20261215T101500Z.mcap   # after a crash\n"
        ),
    )
    q = rsub.add_parser(
        "info",
        help="channels, message counts, duration and size of a recording",
        formatter_class=fmt,
        description=(
            "Channels, message counts, duration and size.\n\n"
            "example:\n  grasp recording info run.mcap\n"
        ),
    )
    q.add_argument("file", type=Path)
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_info)
    q = rsub.add_parser(
        "repair",
        help="give a recording that was not closed (crash, kill -9) its summary",
        formatter_class=fmt,
        description=(
            "Rewrite a recording that the console could not close (it was killed) so that\n"
            "every MCAP tool opens it: every complete message is kept. In place (the\n"
            "original is kept as FILE.broken) unless --out is given.\n\n"
            "examples:\n"
            "  grasp recording repair run-20261215T101500Z.mcap\n"
            "  grasp recording repair crashed.mcap --out fixed.mcap\n"
        ),
    )
    q.add_argument("file", type=Path)
    q.add_argument("--out", type=Path, default=None, help="write here instead of in place")
    q.add_argument("--force", action="store_true", help="rewrite a complete file too")
    q.set_defaults(func=cmd_repair)

    p = sub.add_parser(
        "replay",
        help="a recognizer over a recording's frames compared with the recorded one; --serve",
        formatter_class=fmt,
        description=(
            "Replay the camera frames of a recording through a recognizer (its run folder:\n"
            "head and calibrator) and compare with the recorded estimates: target agreement,\n"
            "p̂ differences, and when autonomy acted / would have acted with the recorded or\n"
            "the given θ, dwell and hysteresis. Writes FILE-replay-MODEL.json (summary) and\n"
            ".csv (p̂ traces per frame) unless --out is given.\n"
            "--serve instead plays the recording back in the console (its web app, with\n"
            "login) at --speed times real time: observers see it as a live run, marked as a\n"
            "replay; nothing can be controlled.\n"
            "--calibrator RUN instead keeps each recorded estimate (prediction and\n"
            "uncertainties) and gives it the p̂ of RUN's calibration network (same head\n"
            "kind): when would autonomy have acted with that calibrator? No network runs.\n\n"
            "examples:\n"
            "  grasp replay session-3.mcap --run models/checkpoints/bgru\n"
            "  grasp replay run.mcap --run models/checkpoints/bmlp --threshold 0.7 --dwell 3\n"
            "  grasp replay session-3.mcap --calibrator runs/bgru-recalibrated --threshold 0.8\n"
            "  grasp replay session-3.mcap --serve --speed 2 --port 8001  # observers watch\n"
        ),
    )
    p.add_argument("file", type=Path)
    p.add_argument("--run", type=Path, default=None, help="run folder of the recognizer")
    p.add_argument(
        "--calibrator",
        type=Path,
        default=None,
        help="run folder whose calibrator re-scores the recorded estimates",
    )
    add_seed(p, default=None, help="MC-dropout seed; omitted: the recorded one")
    p.add_argument("--threshold", type=float, default=None, help="θ; omitted: the recorded one")
    p.add_argument(
        "--dwell",
        dest="dwell_frames",
        type=int,
        default=None,
        help="dwell frames; omitted: recorded",
    )
    p.add_argument("--hysteresis", type=float, default=None, help="hysteresis h; omitted: recorded")
    p.add_argument("--out", type=Path, default=None, help="report path (without suffix)")
    p.add_argument(
        "--serve", action="store_true", help="play it back in the console for remote review"
    )
    p.add_argument("--speed", type=float, default=1.0, help="with --serve: 1 = real time")
    p.add_argument("--host", default=None, help="with --serve: interface (127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="with --serve: HTTP port (8000)")
    p.add_argument(
        "--database", dest="database_url", default=None, help="with --serve: accounts database"
    )
    p.set_defaults(func=cmd_replay)
