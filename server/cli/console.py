"""``grasp serve``, ``grasp demo`` and the ``grasp bench`` console, load and autonomy runs."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from core.cliargs import Commands, HelpFormatter, add_seed, seed_int
from core.errors import UserError
from server.wire.vocabulary import MODEL_NAMES

log = logging.getLogger(__name__)


def _add_console_flags(p: argparse.ArgumentParser, *, devices: bool) -> None:
    p.add_argument(
        "--config",
        type=Path,
        default=argparse.SUPPRESS,
        help="TOML or JSON config file (see docs/console.md)",
    )
    p.add_argument(
        "--host", default=argparse.SUPPRESS, help="interface to bind (default 127.0.0.1)"
    )
    p.add_argument("--port", type=int, default=argparse.SUPPRESS, help="HTTP port (default 8000)")
    p.add_argument(
        "--viser-port",
        type=int,
        dest="viser_port",
        default=argparse.SUPPRESS,
        help="private loopback port of the 3-D view (8080); clients load it at /viser/",
    )
    p.add_argument("--no-viser", action="store_true", help="do not run the 3-D view")
    if devices:
        p.add_argument(
            "--devices",
            choices=("sim", "real"),
            default=argparse.SUPPRESS,
            help="simulated or real arm",
        )
    p.add_argument(
        "--model",
        choices=MODEL_NAMES,
        default=argparse.SUPPRESS,
        help="recognizer (default bmlp)",
    )
    p.add_argument(
        "--checkpoints", type=Path, default=argparse.SUPPRESS, help="folder with the trained models"
    )
    p.add_argument(
        "--threshold", type=float, default=argparse.SUPPRESS, help="θ in [0, 1] (default 0.5)"
    )
    p.add_argument(
        "--mode", choices=("shared", "manual"), default=argparse.SUPPRESS, help="control mode"
    )
    p.add_argument(
        "--rate",
        type=float,
        dest="rate_hz",
        default=argparse.SUPPRESS,
        help="control-loop rate in Hz (30)",
    )
    p.add_argument(
        "--record",
        type=Path,
        metavar="DIR",
        default=argparse.SUPPRESS,
        help="record every run to MCAP files in DIR (study sessions always are)",
    )
    p.add_argument(
        "--record-camera",
        dest="record_camera",
        choices=("jpeg", "png"),
        default=argparse.SUPPRESS,
        help="camera frames in recordings: jpeg (default) or lossless png (exact replay)",
    )
    p.add_argument(
        "--database",
        dest="database_url",
        default=argparse.SUPPRESS,
        help="SQLAlchemy URL of the console database (default sqlite file under data/)",
    )
    if devices:  # the demo always binds 127.0.0.1 and needs none of these
        p.add_argument(
            "--ssl-certfile",
            dest="ssl_certfile",
            type=Path,
            default=argparse.SUPPRESS,
            help="TLS certificate (PEM): serve HTTPS/WSS",
        )
        p.add_argument(
            "--ssl-keyfile",
            dest="ssl_keyfile",
            type=Path,
            default=argparse.SUPPRESS,
            help="TLS private key (PEM) for --ssl-certfile",
        )
        p.add_argument(
            "--insecure-remote",
            dest="insecure_remote",
            action="store_true",
            default=argparse.SUPPRESS,
            help="allow a non-loopback --host without TLS (passwords travel in clear text)",
        )
        p.add_argument(
            "--forwarded-allow-ips",
            dest="forwarded_allow_ips",
            metavar="IPS",
            default=argparse.SUPPRESS,
            help="comma-separated addresses of reverse proxies whose X-Forwarded-For is "
            "trusted (default: none)",
        )


def _overrides(args: argparse.Namespace, **fixed: Any) -> dict[str, Any]:
    keys = ("host", "port", "viser_port", "devices", "model", "checkpoints", "threshold", "mode")
    extra = (
        "rate_hz",
        "database_url",
        "ssl_certfile",
        "ssl_keyfile",
        "insecure_remote",
        "forwarded_allow_ips",
    )
    out = {k: getattr(args, k, None) for k in (*keys, *extra)}
    if getattr(args, "record", None) is not None:  # --record DIR
        out["record"] = True
        out["recordings_dir"] = args.record
    out["record_camera"] = getattr(args, "record_camera", None)
    if getattr(args, "no_viser", False):
        out["viser"] = False
    out.update(fixed)
    return out


@dataclass(frozen=True)
class ScriptedStart:
    """A scripted run of simulated reaches started with the console (``grasp demo
    --scripted-run N``); ``exit_after`` stops the console when its last reach ends."""

    reaches: int
    seed: int = 0
    exit_after: bool = False


def _watch_run(console: Any, stop: threading.Event) -> None:
    """Set ``stop`` once the scripted run has reached and no reach is active any more
    (the reaches of a run follow each other without a gap)."""
    seen_active = False
    while not stop.wait(0.1):
        got = console.hub.latest()
        if got is None:
            continue
        active = bool(got[1].reach.active)
        if active:
            seen_active = True
        elif seen_active:
            log.info("the scripted run has ended; stopping the console")
            stop.set()


def run_console(
    config: Any, *, banner: bool, demo_login: bool = False, scripted: ScriptedStart | None = None
) -> int:
    """Build, start and serve the console until interrupted. ``demo_login`` prints a
    one-time login URL for the local demo user; ``scripted`` starts a scripted run."""
    from server.app import ServerThread, create_app
    from server.auth.service import open_auth
    from server.routes.study import attach_study
    from server.runtime.assembly import build_console
    from server.study.service import StudyService

    auth = open_auth(config)
    if not demo_login and not any(not u.disabled for u in auth.users.list()):
        log.warning(
            "no enabled users in %s: nobody can log in; add one with "
            "`grasp users add NAME --role admin`",
            config.database_url,
        )
    try:
        if config.loop_process:
            from server.runtime.loop_process import build_loop_process

            console: Any = build_loop_process(config)
        else:
            console = build_console(config)
    except BaseException:
        auth.close()
        raise
    # The study store on the same database; sessions a crash left running are marked
    # interrupted here.
    try:
        study = StudyService(auth.db)
    except BaseException:  # e.g. another console already records into this SQLite file
        auth.close()
        raise
    app = create_app(console, auth=auth, web_dist=config.web_dist)
    attach_study(app, study)
    # Recording (docs/recording.md): every study session, free runs with --record.
    from server.recording.setup import build_recording

    recording = build_recording(console, config, study=study, auth=auth)
    app.state.recording = recording
    app.state.recordings_dir = config.recordings_dir
    try:
        server = ServerThread(
            app,
            host=config.host,
            port=config.port,
            ssl_certfile=config.ssl_certfile,
            ssl_keyfile=config.ssl_keyfile,
            limits=config.server_limits(),
        )
    except OSError as e:
        study.close()
        auth.close()
        raise UserError(
            f"cannot listen on {config.host}:{config.port} ({e.strerror}); pick another --port"
        ) from None
    except Exception as e:  # unreadable TLS files
        study.close()
        auth.close()
        raise UserError(f"cannot set up TLS: {e}; check --ssl-certfile/--ssl-keyfile") from None
    if not server.tls and config.insecure_remote:
        log.warning(
            "serving on %s without TLS (--insecure-remote): passwords and session tokens "
            "travel in clear text",
            config.host,
        )
    stop = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        # SIGTERM (service managers, `kill`) stops as cleanly as Ctrl-C.
        previous = signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    try:
        console.start()
        if config.record:
            recording.start_free_run()
        server.start()
        url = server.url
        print(f"console:  {url}/", flush=True)
        if demo_login:
            user = auth.ensure_demo_user()
            token = auth.issue_one_time(user)
            ttl = int(auth.one_time.ttl_s)
            print(f"log in:   {url}/?token={token}", flush=True)
            print(f"          (one-time link for the local demo user, valid {ttl} s)", flush=True)
        view = console.viser_url
        print(f"3-D view: {url + view if view else 'off'}", flush=True)
        if scripted is not None:
            from server.wire.protocol import ScriptedRun

            ack = console.control(
                ScriptedRun(type="scripted_run", count=scripted.reaches, seed=scripted.seed),
                source="",
            )
            if not ack.ok:
                raise UserError(f"the scripted run was refused: {ack.error}")
            print(f"scripted run of {scripted.reaches} reaches (seed {scripted.seed})", flush=True)
            if scripted.exit_after:
                threading.Thread(
                    target=_watch_run, args=(console, stop), name="run-watch", daemon=True
                ).start()
        if banner:
            print(
                "pick a target with the number keys or start a scripted run; "
                "Ctrl-C stops the console",
                flush=True,
            )
        stop.wait()
    except KeyboardInterrupt:
        print("stopping", flush=True)
    finally:
        server.stop()
        recording.close()
        console.stop()
        study.close()
        auth.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from server.settings import load_config

    return run_console(load_config(getattr(args, "config", None), _overrides(args)), banner=False)


def _sim_world(args: argparse.Namespace) -> dict[str, Any]:
    """``devices`` for the demo: the simulated arm, with the world the flags ask for."""
    sim: dict[str, Any] = {}
    if getattr(args, "background", None) is not None:
        sim["background"] = args.background
    if getattr(args, "lighting", None) is not None:
        sim["lighting"] = args.lighting
    if getattr(args, "corrupt", None):
        sim["corruptions"] = list(args.corrupt)
    return {"kind": "sim", "sim": sim} if sim else {"kind": "sim"}


def cmd_demo(args: argparse.Namespace) -> int:
    from server.settings import load_config

    config = load_config(
        getattr(args, "config", None), _overrides(args, devices=_sim_world(args), host="127.0.0.1")
    )
    from server.wire.protocol import MAX_RUN_LENGTH

    scripted = None
    if args.scripted_run is not None:
        if not 1 <= args.scripted_run <= MAX_RUN_LENGTH:
            raise UserError(f"--scripted-run takes 1 to {MAX_RUN_LENGTH} reaches")
        scripted = ScriptedStart(args.scripted_run, args.run_seed, args.exit_after_run)
    elif args.exit_after_run:
        raise UserError("--exit-after-run needs --scripted-run N")
    return run_console(config, banner=True, demo_login=True, scripted=scripted)


def _corruption_arg(v: str) -> str:
    from hardware.config import parse_corruptions

    try:
        parse_corruptions([v])
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return v


def _add_world_flags(p: argparse.ArgumentParser) -> None:
    from sim.names import BACKGROUNDS, HELDOUT_BACKGROUND

    p.add_argument(
        "--background",
        choices=BACKGROUNDS,
        default=None,
        help=f"the simulated scene's background (bg0; {HELDOUT_BACKGROUND} was never trained on)",
    )
    p.add_argument(
        "--lighting", type=float, default=None, help="scale of the scene's lights (1 = as built)"
    )
    p.add_argument(
        "--corrupt",
        action="append",
        type=_corruption_arg,
        metavar="NAME:SEVERITY",
        help="a camera corruption on every frame (repeatable, applied in order), e.g. "
        "jpeg:3 gaussian_noise:2 (names: grasp robustness --help)",
    )
    p.add_argument(
        "--scripted-run",
        type=int,
        default=None,
        metavar="N",
        help="start a scripted run of N simulated reaches (random targets)",
    )
    p.add_argument(
        "--run-seed", type=seed_int, default=0, help="seed of the scripted run's targets"
    )
    p.add_argument(
        "--exit-after-run",
        action="store_true",
        help="stop the console when the scripted run ends (recordings close)",
    )


def cmd_bench_console(args: argparse.Namespace) -> int:
    from server.bench.console import format_report, run_console_bench

    if args.seconds <= 0:
        raise UserError("--seconds must be positive, e.g. --seconds 10")
    observers = sorted({int(n) for n in args.observers})
    if not observers or min(observers) < 1:
        raise UserError("--observers needs positive counts, e.g. --observers 1 10")
    report = run_console_bench(
        seconds=args.seconds,
        observers=observers,
        rate_hz=args.rate_hz,
        checkpoints=args.checkpoints,
        model=args.model,
        record=args.record,
        reach=args.reach,
        in_process=not args.loop_process,
    )
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(format_report(report))
    return 0


def cmd_bench_load(args: argparse.Namespace) -> int:
    from server.bench.load import format_report, run_load_bench

    if args.seconds <= 0:
        raise UserError("--seconds must be positive, e.g. --seconds 15")
    if args.flooders < 0 or args.observers < 0 or args.trials < 1 or args.idle_trials < 0:
        raise UserError("--flooders/--observers/--idle-trials must be >= 0 and --trials >= 1")
    if args.idle_seconds < 0:
        raise UserError("--idle-seconds must be >= 0, e.g. --idle-seconds 5")
    if not 0 < args.heartbeat_ms <= 1000:
        raise UserError("--heartbeat-ms must be in (0, 1000], e.g. --heartbeat-ms 100")
    if not -20 <= args.loop_nice <= 19 or not 0 <= args.load_nice <= 19:
        raise UserError("--loop-nice must be in [-20, 19] and --load-nice in [0, 19]")
    report = run_load_bench(
        seconds=args.seconds,
        idle_seconds=args.idle_seconds,
        flooders=args.flooders,
        observers=args.observers,
        trials=args.trials,
        idle_trials=args.idle_trials,
        heartbeat_s=args.heartbeat_ms / 1e3,
        load_nice=args.load_nice,
        loop_nice=args.loop_nice,
        rate_hz=args.rate_hz,
        checkpoints=args.checkpoints,
        model=args.model,
        in_process=args.in_process,
    )
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def cmd_bench_autonomy(args: argparse.Namespace) -> int:
    from server.bench.autonomy import format_report, run_autonomy_bench

    if args.reaches < 1:
        raise UserError("--reaches must be at least 1, e.g. --reaches 12")
    report = run_autonomy_bench(
        reaches=args.reaches,
        seed=args.seed,
        threshold=args.threshold,
        image_size=args.image_size,
        checkpoints=args.checkpoints,
        model=args.model,
    )
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def cmd_bench_keys(args: argparse.Namespace) -> int:
    from server.bench.keys import format_report, run_keys_bench

    if args.trials < 1:
        raise UserError("--trials must be at least 1, e.g. --trials 20")
    report = run_keys_bench(
        trials=args.trials,
        rate_hz=args.rate_hz,
        checkpoints=args.checkpoints,
        model=args.model,
        in_process=args.in_process,
        view3d=args.view3d,
        view_hidden=args.view_hidden,
        hogs=args.hogs,
        holds=args.holds,
        hold_s=args.hold_s,
    )
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def register(sub: Commands) -> None:
    fmt = HelpFormatter
    p = sub.add_parser(
        "serve",
        help="run the operator console (real or simulated devices)",
        formatter_class=fmt,
        description=(
            "Run the console: control loop, web app and 3-D view.\n"
            "Settings: defaults < --config file < GRASP_* environment < flags.\n"
            "Everyone logs in (add users with `grasp users add`); a non-loopback --host\n"
            "needs TLS or --insecure-remote (docs/security.md).\n\n"
            "examples:\n"
            "  grasp serve                                  # simulated arm, 127.0.0.1:8000\n"
            "  grasp serve --devices real --config arm.toml # camera + Maestro from a file\n"
            "  grasp serve --port 9000 --no-viser --threshold 0.6\n"
            "  grasp serve --record recordings/             # MCAP file of every run\n"
            "  grasp serve --host 0.0.0.0 --ssl-certfile cert.pem --ssl-keyfile key.pem\n"
        ),
    )
    _add_console_flags(p, devices=True)
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser(
        "demo",
        help="the console on the simulated arm with the shipped models",
        formatter_class=fmt,
        description=(
            "Run the console on the simulated arm with the shipped models, on 127.0.0.1;\n"
            "prints the console URL, a one-time login link for a local demo admin (valid\n"
            "once, for a few minutes) and the 3-D view URL.\n\n"
            "examples:\n"
            "  grasp demo\n"
            "  grasp demo --model bgru --port 8001\n"
            "  grasp demo --record data/recordings --scripted-run 20 --exit-after-run\n"
            "  grasp demo --background bg4 --lighting 0.6 --corrupt jpeg:3 --record rec/\n"
        ),
    )
    _add_console_flags(p, devices=False)
    _add_world_flags(p)
    p.set_defaults(func=cmd_demo)

    bsub = sub.group("bench")
    p = bsub.add_parser(
        "console",
        help="frame-capture-to-telemetry latency with 1 and 10 observers",
        formatter_class=fmt,
        description=(
            "Run the console on the simulated arm and measure, with real WebSocket\n"
            "observers on 127.0.0.1, the latency from frame capture to telemetry receipt\n"
            "(p50/p95) and the loop rate, for each observer count. Uses the shipped model\n"
            "when installed, otherwise runs the loop without a recognizer (and says so).\n\n"
            "examples:\n"
            "  grasp bench console\n"
            "  grasp bench console --seconds 20 --observers 1 10 --json\n"
            "  grasp bench console --reach --record   # with vs without recording\n"
        ),
    )
    p.add_argument("--seconds", type=float, default=10.0, help="measuring time per run")
    p.add_argument("--observers", type=int, nargs="+", default=[1, 10], help="client counts")
    p.add_argument("--rate", type=float, dest="rate_hz", default=30.0, help="loop rate in Hz")
    p.add_argument("--model", choices=MODEL_NAMES, default="bmlp")
    p.add_argument("--checkpoints", type=Path, default=None, help="trained models folder")
    p.add_argument(
        "--record", action="store_true", help="record to MCAP meanwhile (size in the report)"
    )
    p.add_argument(
        "--reach", action="store_true", help="the simulated arm keeps reaching (scripted run)"
    )
    p.add_argument(
        "--loop-process",
        dest="loop_process",
        action="store_true",
        help="the loop in its own process, as grasp serve runs it (default: in this one)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bench_console)

    p = bsub.add_parser(
        "load",
        help="loop rate and deadman stop time under a login flood and observers",
        formatter_class=fmt,
        description=(
            "Run the console on the simulated arm, first idle, then while another process\n"
            "floods it with failed logins and reads telemetry on many WebSockets; report\n"
            "for both the loop rate and overruns (and their ratio), the deadman stop time\n"
            "(a control client holding an arrow goes silent: time until the wrist stops;\n"
            "p50/p95/max, over the bound, live keys released early) and the success of\n"
            "right-password logins from another address.\n\n"
            "examples:\n"
            "  grasp bench load\n"
            "  grasp bench load --flooders 16 --observers 20 --seconds 20 --json\n"
            "  grasp bench load --trials 20 --idle-trials 20\n"
            "  grasp bench load --in-process                   # loop in the web process\n"
        ),
    )
    p.add_argument("--seconds", type=float, default=15.0, help="least time under load")
    p.add_argument("--idle-seconds", type=float, default=5.0, help="least time without load")
    p.add_argument("--flooders", type=int, default=16, help="failed-login clients")
    p.add_argument("--observers", type=int, default=20, help="telemetry WebSocket clients")
    p.add_argument("--trials", type=int, default=20, help="deadman trials under load")
    p.add_argument("--idle-trials", type=int, default=10, help="deadman trials without load")
    p.add_argument(
        "--heartbeat-ms",
        type=float,
        default=100.0,
        help="heartbeat interval of the control client (the page sends one every 100 ms)",
    )
    p.add_argument(
        "--loop-nice",
        type=int,
        default=-5,
        metavar="N",
        help="niceness change of the loop process (loop_nice; below 0 needs privilege)",
    )
    p.add_argument(
        "--load-nice",
        type=int,
        default=0,
        metavar="N",
        help="niceness of the load process (e.g. 10: its clients stand for other machines)",
    )
    p.add_argument(
        "--in-process",
        action="store_true",
        dest="in_process",
        help="run the loop as a thread of the web process (the old layout) for comparison",
    )
    p.add_argument("--rate", type=float, dest="rate_hz", default=30.0, help="loop rate in Hz")
    p.add_argument("--model", choices=MODEL_NAMES, default="bmlp")
    p.add_argument("--checkpoints", type=Path, default=None, help="trained models folder")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bench_load)

    p = bsub.add_parser(
        "autonomy",
        help="wrong turns and time to the correct turn with hysteresis / dwell settings",
        formatter_class=fmt,
        description=(
            "Run the same scripted run of simulated reaches (shipped recognizer, real loop\n"
            "and wrist control unit, simulated clock, no operator input) with the paper's\n"
            "rule and with hysteresis and dwell, and report wrong turns, reaches ending\n"
            "on a wrong angle, time to the correct turn and active/holding flicker.\n\n"
            "examples:\n"
            "  grasp bench autonomy\n"
            "  grasp bench autonomy --reaches 24 --seed 1 --json\n"
        ),
    )
    p.add_argument("--reaches", type=int, default=12, help="reaches in the scripted run")
    add_seed(p, help="seed of targets and trajectories")
    p.add_argument("--threshold", type=float, default=0.5, help="θ")
    p.add_argument("--image-size", type=int, dest="image_size", default=224, help="render px")
    p.add_argument("--model", choices=MODEL_NAMES, default="bmlp")
    p.add_argument("--checkpoints", type=Path, default=None, help="trained models folder")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bench_autonomy)

    p = bsub.add_parser(
        "keys",
        help="keydown in a real browser → servo command latency",
        formatter_class=fmt,
        description=(
            "Run the console (simulated arm, manual mode) with the built web client and\n"
            "press arrow keys in headless Chromium; report the time from each key press\n"
            "to the servo command that turns the wrist (p50/p95/max). Needs web/dist\n"
            "(make web), playwright and /usr/bin/chromium.\n\n"
            "examples:\n"
            "  grasp bench keys\n"
            "  grasp bench keys --trials 40 --json\n"
            "  grasp bench keys --view3d --holds 3 --hogs 2\n"
            "  grasp bench keys --view3d --view-hidden --holds 2\n"
        ),
    )
    p.add_argument("--trials", type=int, default=20, help="key presses")
    p.add_argument(
        "--view3d",
        action="store_true",
        help="run the console with its 3-D view, visible in the page (software GL)",
    )
    p.add_argument(
        "--view-hidden",
        action="store_true",
        dest="view_hidden",
        help="with --view3d: the page's 3-D view hidden, as its Hide button leaves it",
    )
    p.add_argument("--hogs", type=int, default=0, help="CPU-burning processes during the run")
    p.add_argument(
        "--holds",
        type=int,
        default=0,
        help="hold → that many times: angle moved vs expected, early releases",
    )
    p.add_argument("--hold-s", type=float, dest="hold_s", default=2.0, help="seconds per hold")
    p.add_argument(
        "--in-process",
        action="store_true",
        dest="in_process",
        help="run the loop as a thread of the web process, for comparison",
    )
    p.add_argument("--rate", type=float, dest="rate_hz", default=30.0, help="loop rate in Hz")
    p.add_argument("--model", choices=MODEL_NAMES, default="bmlp")
    p.add_argument("--checkpoints", type=Path, default=None, help="trained models folder")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bench_keys)
