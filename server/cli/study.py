"""``grasp study …``: the study store from the command line, a study-only API server,
and the simulated study."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from core.cliargs import Commands, HelpFormatter, add_seed
from core.errors import UserError
from server.wire.vocabulary import MODEL_NAMES

log = logging.getLogger(__name__)


def _db_url(args: argparse.Namespace) -> str:
    from server.db.engine import sqlite_url

    if args.db_url:
        return str(args.db_url)
    return sqlite_url(Path(args.db))


def _service(args: argparse.Namespace, *, recover: bool = False) -> Any:
    """The study store of ``--db``; only a server (``recover``) marks sessions left
    running as interrupted — the other commands may run beside a live console."""
    from server.db.engine import open_database
    from server.study.service import StudyService

    return StudyService(open_database(_db_url(args)), recover=recover)


def _close(svc: Any) -> None:
    svc.close()
    svc.db.close()


def study_app(service: Any, auth: Any) -> Any:
    """A FastAPI app serving only the study API and login (no console, no devices);
    ``auth`` (``server.auth.Auth``) guards it like the console's."""
    from fastapi import FastAPI

    from server.routes import auth as auth_routes
    from server.routes.study import attach_study, router
    from server.serving.limits import MAX_BODY

    app = FastAPI(title="Grasp Console study API", max_body_size=MAX_BODY)
    app.state.auth = auth
    app.include_router(auth_routes.router)
    app.include_router(router)
    attach_study(app, service)
    return app


def cmd_serve(args: argparse.Namespace) -> int:
    from server.app import ServerThread
    from server.auth.service import Auth

    svc = _service(args, recover=True)
    auth = Auth(svc.db)
    if not any(not u.disabled for u in auth.users.list()):
        log.warning(
            "no enabled users in %s: nobody can log in; add one with "
            "`grasp users add NAME --role clinician`",
            svc.db.url,
        )
    try:
        try:
            server = ServerThread(study_app(svc, auth), host=args.host, port=args.port)
        except OSError as e:
            raise UserError(
                f"cannot listen on {args.host}:{args.port} ({e.strerror}); pick another --port"
            ) from None
        stop = threading.Event()
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
        server.start()
        if svc.recovered:
            print(f"interrupted sessions: {svc.recovered}", flush=True)
        print(f"study API: {server.url}/api", flush=True)
        try:
            stop.wait()
        except KeyboardInterrupt:
            print("stopping", flush=True)
        finally:
            server.stop()
    finally:
        _close(svc)
    return 0


def cmd_add(args: argparse.Namespace) -> int:
    from server.study.schemas import ParticipantCreate

    svc = _service(args)
    try:
        try:
            body = ParticipantCreate(code=args.code, seed=args.seed, notes=args.notes)
        except ValueError as e:
            raise UserError(
                f"participant code {args.code!r} is not valid: use letters, digits, . _ -"
            ) from e
        p = svc.create_participant(body)
    finally:
        _close(svc)
    print(f"participant {p.code}: id {p.id}, index {p.index}, seed {p.seed}, {p.first_mode} first")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    svc = _service(args)
    try:
        for p in svc.participants():
            print(f"{p.id:4d}  {p.code:16s} {p.first_mode:6s} first  {p.completed}/{p.total} done")
    finally:
        _close(svc)
    return 0


def cmd_results(args: argparse.Namespace) -> int:
    from server.study.export import results_csv
    from server.study.stats import markdown_table

    svc = _service(args)
    try:
        res = svc.results()
    finally:
        _close(svc)
    if args.format == "csv":
        sys.stdout.write(results_csv(res))
    elif args.format == "json":
        print(json.dumps(res.model_dump(), indent=2))
    else:
        sys.stdout.write(markdown_table(res))
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from server.study.schemas import Results
    from server.study.simulate import SimConfig, resolve_recognizer, simulate_study
    from server.study.stats import markdown_table

    cfg = SimConfig()
    if args.params is not None:
        try:
            data = json.loads(Path(args.params).read_text())
        except (OSError, ValueError) as e:
            raise UserError(f"cannot read --params {args.params}: {e}") from e
        cfg = SimConfig.from_json(data)
    cfg.participants = args.participants
    if args.seed is not None:
        cfg.seed = args.seed
    for name in ("rate_hz", "image_size", "mc_samples", "max_sessions"):
        v = getattr(args, name)
        if v is not None:
            setattr(cfg, name, v)
    cfg.validate()
    rec, run = resolve_recognizer(
        args.run, args.checkpoints, args.model, cfg.mc_samples, args.backbone
    )
    summary = simulate_study(cfg, rec, Path(args.out), run=run, progress=not args.no_progress)
    print(markdown_table(Results.model_validate(summary["results"])), end="")
    print(f"written: {args.out}/table.md, results.csv, results.json, study.db")
    return 0


def _register_simulate(ssub: Commands, fmt: type[argparse.HelpFormatter]) -> None:
    p = ssub.add_parser(
        "simulate",
        help="run the whole study protocol in the sim with simulated participants",
        formatter_class=fmt,
        description=(
            "Run every participant's 24 sessions in the simulator (real control loop,\n"
            "simulated arm, trained recognizer, wrist control unit) with a simulated\n"
            "participant, under shared and manual control; write the Table III analogue\n"
            "(table.md, results.csv, results.json) and the session store (study.db).\n"
            "Participant parameters: docs/study.md; override them with --params FILE.json.\n\n"
            "examples:\n"
            "  grasp study simulate --participants 2 --out sim-study --run runs/bmlp\n"
            "  grasp study simulate --participants 4 --out s4 --seed 3 --params p.json\n"
        ),
    )
    p.add_argument("--participants", type=int, default=2, help="simulated participants")
    p.add_argument("--out", type=Path, required=True, help="output folder (new)")
    add_seed(p, default=None, help="seed (default 0)")
    p.add_argument("--run", type=Path, default=None, help="trained run folder (grasp train)")
    p.add_argument(
        "--checkpoints", type=Path, default=Path("models/checkpoints"), help="shipped models"
    )
    p.add_argument("--model", choices=MODEL_NAMES, default="bmlp", help="shipped model")
    p.add_argument(
        "--backbone", type=Path, default=None, help="backbone file the run was trained on"
    )
    p.add_argument("--params", type=Path, default=None, help="JSON with SimConfig fields")
    p.add_argument(
        "--rate", dest="rate_hz", type=float, default=None, help="loop rate, Hz (30, the console's)"
    )
    p.add_argument(
        "--image-size",
        dest="image_size",
        type=int,
        default=None,
        help="camera render px (default: the recognizer's input size)",
    )
    p.add_argument("--mc-samples", dest="mc_samples", type=int, default=None, help="T (100)")
    p.add_argument(
        "--sessions",
        dest="max_sessions",
        type=int,
        default=None,
        help="sessions per participant (24)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_simulate)


def _add_db(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", default="study.db", help="SQLite file of the study")
    p.add_argument(
        "--db-url", dest="db_url", default=None, help="any SQLAlchemy URL instead of --db"
    )


def register(sub: Commands) -> None:
    fmt = HelpFormatter
    ssub = sub.add_group(
        "study",
        dest="study_command",
        help="user-study store, results and the simulated study",
        formatter_class=fmt,
        description=(
            "The user study (docs/study.md): participants, sessions, Table III results.\n\n"
            "examples:\n"
            "  grasp study add P01 --db study.db\n"
            "  grasp study results --db study.db --format csv\n"
            "  grasp study simulate --participants 2 --out sim-study\n"
        ),
    )

    p = ssub.add_parser(
        "add",
        help="add a participant (and their 24-session schedule)",
        formatter_class=fmt,
        description=(
            "Add a participant; the schedule is generated from the seed (default: from\n"
            "the code) and the participant's index (mode order alternates by index).\n\n"
            "examples:\n"
            "  grasp study add P01\n"
            "  grasp study add P02 --seed 7 --notes 'left-handed' --db study.db\n"
        ),
    )
    p.add_argument("code", help="participant code (letters, digits, . _ -)")
    add_seed(p, default=None, help="schedule seed")
    p.add_argument("--notes", default="", help="free text")
    _add_db(p)
    p.set_defaults(func=cmd_add)

    p = ssub.add_parser(
        "list",
        help="participants and their progress",
        formatter_class=fmt,
        description="List participants.\n\nexamples:\n  grasp study list --db study.db\n",
    )
    _add_db(p)
    p.set_defaults(func=cmd_list)

    p = ssub.add_parser(
        "results",
        help="Table III: mean (SD) session time per participant and mode",
        formatter_class=fmt,
        description=(
            "Table III from the completed sessions: mean (SD) after dropping the highest\n"
            "and lowest session, and the improvement of shared over manual control.\n\n"
            "examples:\n"
            "  grasp study results --db study.db\n"
            "  grasp study results --db study.db --format csv > results.csv\n"
        ),
    )
    p.add_argument("--format", choices=("markdown", "csv", "json"), default="markdown")
    _add_db(p)
    p.set_defaults(func=cmd_results)

    p = ssub.add_parser(
        "serve",
        help="serve only the study REST API (no console)",
        formatter_class=fmt,
        description=(
            "Serve the study REST API on its own (no arm, no control loop), e.g. to\n"
            "review results. Sessions left running by a crash are marked interrupted.\n\n"
            "examples:\n"
            "  grasp study serve --db study.db --port 8002\n"
        ),
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to bind")
    p.add_argument("--port", type=int, default=8002, help="HTTP port (0: any free port)")
    _add_db(p)
    p.set_defaults(func=cmd_serve)

    _register_simulate(ssub, fmt)
