"""The simulated user study: the whole protocol, in the sim, with a simulated participant.

``grasp study simulate --participants N --out DIR`` runs every participant's 24-session
schedule (:mod:`server.study.protocol`) under shared and manual control and writes the
Table III analogue. This module is the harness; the participant's behaviour is in
:mod:`server.study.participant` and the command line in :mod:`server.cli.study`. Nothing
is a constant: every session time is the sum of what happened in the simulation, on a
simulated clock:

- the **real control path**: :class:`~server.control.loop.ControlLoop` ticking at
  ``rate_hz`` over a :class:`~hardware.sim_arm.SimArm` (MuJoCo renders of the forearm
  camera at ``image_size``), the recognizer of a trained run (``--run``, or the shipped
  one in ``models/checkpoints/<model>``) and the real
  :class:`~server.control.wrist.WristControlUnit` (θ = 0.5, 3 s manual override; manual
  mode is θ = 1). The simulated participant only presses keys (arrows, space) through
  the loop, exactly like the browser does;
- the **real study store**: each session is started, marked and stopped through
  :class:`~server.study.service.StudyService` on ``DIR/study.db`` with the
  :class:`~server.study.recorder.ConsoleRecorder` attached, so the results come from
  the same statistics code as a real study (``grasp study results --db DIR/study.db``).

Fidelity: by default the loop ticks at the console's 30 Hz of simulated time while the
participant reaches or rotates (2 Hz while nothing can change) and the forearm camera is
rendered at the recognizer's own input size, so the recognizer sees what it sees in the
console; see docs/study.md for the measured run time.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.errors import UserError
from models.inference.estimate import Recognizer
from server.study.participant import SEAT, ParticipantModel, _Session
from server.study.protocol import (
    OBJECTS,
    SESSIONS_PER_PARTICIPANT,
    Action,
    Mode,
)
from server.wire.vocabulary import Key

log = logging.getLogger(__name__)


class _QuietSkipAhead(logging.Filter):
    """A cached arm idle between sessions is skipped ahead on the simulated clock; that
    is expected here, so its "fell behind" warning is dropped while simulating."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "fell" not in record.getMessage()


@dataclass
class SimConfig:
    """The whole simulated study."""

    participants: int = 2
    seed: int = 0
    rate_hz: float = 30.0  # loop rate while reaching / rotating (the console's)
    idle_hz: float = 2.0  # loop rate while nothing can change (transport, waiting)
    image_size: int | None = None  # camera render side; None: the recognizer's input size
    mc_samples: int = 100  # T of the recognizer
    threshold: float = 0.5
    suspend_s: float = 3.0
    manual_rate_deg_s: float = 60.0
    background: str = "bg0"
    max_sessions: int = SESSIONS_PER_PARTICIPANT  # per participant (micro runs: fewer)
    participant: ParticipantModel = field(default_factory=ParticipantModel)

    def validate(self) -> None:
        if not 1 <= self.participants <= 100:
            raise UserError("--participants must be in 1..100")
        if not 1 <= self.max_sessions <= SESSIONS_PER_PARTICIPANT:
            raise UserError(f"max_sessions must be in 1..{SESSIONS_PER_PARTICIPANT}")
        if not 2.0 <= self.rate_hz <= 60.0:
            raise UserError("rate_hz must be in 2..60")
        if not 1.0 <= self.idle_hz <= self.rate_hz:
            raise UserError("idle_hz must be in 1..rate_hz")
        if self.image_size is not None and not 16 <= self.image_size <= 256:
            raise UserError("image_size must be in 16..256")
        if self.participant.tolerance_deg <= self.manual_rate_deg_s / self.rate_hz:
            raise UserError(
                "tolerance_deg must exceed one tick of manual rotation "
                "(manual_rate_deg_s / rate_hz); raise rate_hz or tolerance_deg"
            )
        if not 1 <= self.mc_samples <= 1000:
            raise UserError("mc_samples must be in 1..1000")
        self.participant.validate()

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SimConfig:
        d = dict(data)
        pm = d.pop("participant", {}) or {}
        names = {f.name for f in dataclasses.fields(cls)}
        pnames = {f.name for f in dataclasses.fields(ParticipantModel)}
        bad = (set(d) - names) | {f"participant.{k}" for k in set(pm) - pnames}
        if bad:
            raise UserError(f"unknown simulation parameters {sorted(bad)}; see docs/study.md")
        return cls(**d, participant=ParticipantModel(**pm))


# --------------------------------------------------------------------------- the clock


class SimClock:
    """Simulated time: the loop, the arm and the study service all read it."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Simulation:
    """Owns the clock, the arms (one world per object placement), the loop and the
    study service of one simulated study."""

    def __init__(self, cfg: SimConfig, recognizer: Recognizer, out: Path) -> None:
        from server.db.engine import open_database, sqlite_url
        from server.study.recorder import ConsoleRecorder
        from server.study.service import StudyService

        cfg.validate()
        self.cfg = cfg
        self.recognizer = recognizer
        self.rng = np.random.default_rng([cfg.seed, 7])
        self.clock = SimClock()
        self.db = open_database(sqlite_url(out / "study.db"))
        self.service = StudyService(self.db, clock=self.clock)
        self.recorder = ConsoleRecorder(self.service)
        self._arms: dict[tuple[int, ...], Any] = {}
        self.arm: Any = None
        self.loop: Any = None
        self.unit: Any = None
        self.gripper_s = 0.3
        self.logs: list[dict[str, Any]] = []
        names = tuple(recognizer.class_names)
        from sim.scene import DEFINED_TARGETS

        self.class_names = names
        self.grasp_angles = {
            i: float(DEFINED_TARGETS[i].grasp_angle_deg)
            for i in range(min(len(names), len(DEFINED_TARGETS)))
        }
        want = tuple(o.name for o in DEFINED_TARGETS)
        if names != want[: len(names)] or len(names) < 3:
            raise UserError(
                f"the recognizer knows classes {names}; the simulated study needs one trained "
                f"on the scene's targets {want}"
            )

    def close(self) -> None:
        for arm in self._arms.values():
            arm.close()
        self.recorder.detach()
        self.service.close()
        self.db.close()

    # -- devices -------------------------------------------------------------------------
    def _arm_for(self, permutation: tuple[int, int, int]) -> Any:
        from hardware.config import SimArmConfig
        from hardware.sim_arm import SimArm

        slots = [3, 3, 3, 3]
        for k, col in enumerate(permutation):
            slots[col] = OBJECTS[k].target
        used = {o.target for o in OBJECTS}
        slots[3] = next(c for c in range(4) if c not in used)
        key = tuple(slots)
        if key not in self._arms:
            size = self.cfg.image_size or recognizer_input_size(self.recognizer)
            cfg = SimArmConfig(
                background=self.cfg.background,
                permutation=(slots[0], slots[1], slots[2], slots[3]),
                width=size,
                height=size,
                fps=self.cfg.rate_hz,
            )
            self._arms[key] = SimArm(cfg, clock=self.clock)
        return self._arms[key]

    def begin_session(self, mode: Mode, permutation: tuple[int, int, int]) -> None:
        from server.control.loop import ControlLoop
        from server.control.wrist import WristConfig, WristControlUnit
        from server.runtime.telemetry import Snapshot

        self.arm = self._arm_for(permutation)
        self.gripper_s = float(self.arm.config.gripper_time_s)
        self.unit = WristControlUnit(
            WristConfig(
                threshold=self.cfg.threshold,
                suspend_s=self.cfg.suspend_s,
                manual_rate_deg_s=self.cfg.manual_rate_deg_s,
                mode=mode,
                grasp_angles=self.grasp_angles,
            )
        )
        names, thr = self.class_names, self.cfg.threshold

        def on_tick(tick: Any) -> None:
            self.recorder.on_tick(Snapshot(tick=tick, class_names=names, threshold=thr, mode=mode))

        self.loop = ControlLoop(
            self.arm.camera,
            self.arm.bus,
            None,
            self.unit,
            rate_hz=self.cfg.rate_hz,
            clock=self.clock,
            on_tick=on_tick,
        )
        # settle the wrist at 0° (not part of the session)
        self.arm.cancel_reach()
        for _ in range(int(self.cfg.rate_hz)):
            self.tick()

    def tick(self, dt: float | None = None) -> None:
        self.loop.run_once()
        self.clock.now += 1.0 / self.cfg.rate_hz if dt is None else dt

    def arm_wrist(self) -> float:
        last = self.loop.last_tick
        return 0.0 if last is None else float(last.arm.wrist_deg)

    def key(self, kind: str, key: str) -> None:
        from server.control.wrist import InputEvent
        from server.wire.protocol import KeyDown, KeyUp

        k: Key = "space" if key == "space" else ("left" if key == "left" else "right")
        down = kind == "keydown"
        self.loop.submit(InputEvent(kind="keydown" if down else "keyup", key=k, t=self.clock.now))
        msg = KeyDown(type="keydown", key=k) if down else KeyUp(type="keyup", key=k)
        self.recorder.on_control(msg)

    def heartbeat(self) -> None:
        from server.control.wrist import InputEvent

        self.loop.submit(InputEvent(kind="heartbeat", t=self.clock.now))

    def reach(self, column: int, *, far: bool, speed: float) -> Any:
        from sim.trajectories import GrTjParams, human_trial

        base = GrTjParams()
        prm = dataclasses.replace(
            base,
            seat_distance=base.seat_distance + (self.cfg.participant.row_spacing_m if far else 0.0),
            duration_base=base.duration_base * speed,
            duration_per_metre=base.duration_per_metre * speed,
        )
        return human_trial(column, self.rng, seat=SEAT, fps=self.cfg.rate_hz, params=prm)

    # -- the study -----------------------------------------------------------------------
    def participant_codes(self) -> list[str]:
        return [f"S{i + 1:02d}" for i in range(self.cfg.participants)]

    def run(self, progress: Callable[[], None] | None = None) -> None:
        from server.study.schemas import ParticipantCreate

        for i, code in enumerate(self.participant_codes()):
            p = self.service.create_participant(
                ParticipantCreate(code=code, seed=self.cfg.seed * 1000 + i)
            )
            speed = float(max(0.7, self.rng.normal(1.0, self.cfg.participant.speed_sd)))
            for _ in range(self.cfg.max_sessions):
                nxt = self.service.participant(p.id).next_session
                assert nxt is not None
                self.begin_session(
                    nxt.mode, (nxt.permutation[0], nxt.permutation[1], nxt.permutation[2])
                )
                s = self.service.start_next(p.id)
                runner = _Session(self, s.mode, [*_actions(s.permutation)], speed)
                actions = []
                for j, a in enumerate(runner.actions):
                    actions.append(runner.action(a, first=j == 0))
                    self.service.mark(s.id)
                done = self.service.stop(s.id)
                self.logs.append(
                    {
                        "participant": code,
                        "session": s.id,
                        "ordinal": s.ordinal,
                        "mode": s.mode,
                        "permutation": s.permutation,
                        "start_number": s.start_number,
                        "duration_s": done.duration_s,
                        "speed": speed,
                        "actions": [dataclasses.asdict(x) for x in actions],
                    }
                )
                if progress is not None:
                    progress()


def _actions(permutation: list[int]) -> Iterator[Action]:
    from server.study.protocol import session_actions

    yield from session_actions(permutation)


# --------------------------------------------------------------------------- outputs


def write_outputs(sim: Simulation, out: Path, *, elapsed_s: float, run: str) -> dict[str, Any]:
    from server.study.export import plot_data, results_csv
    from server.study.stats import markdown_table

    res = sim.service.results()
    logs = sim.logs
    auto = [
        a["autonomous"]
        for s in logs
        if s["mode"] == "shared"
        for a in s["actions"]
        if a["needed_rotation"]
    ]
    frac = (sum(auto) / len(auto)) if auto else None
    summary: dict[str, Any] = {
        "results": res.model_dump(),
        "plot": plot_data(res),
        "config": sim.cfg.to_json(),
        "recognizer": run,
        "elapsed_s": elapsed_s,
        "sessions": logs,
        "shared_actions_autonomous_fraction": frac,
    }
    (out / "results.json").write_text(json.dumps(summary, indent=2, default=str))
    (out / "results.csv").write_text(results_csv(res))
    md = [
        "# Simulated user study (Table III analogue)",
        "",
        f"Recognizer: `{run}`; {sim.cfg.participants} simulated participants, "
        f"{sim.cfg.max_sessions} sessions each; seed {sim.cfg.seed}.",
        "Mean (SD) session time in seconds after dropping the highest and lowest session.",
        "",
        markdown_table(res),
    ]
    if frac is not None:
        md.append(
            "Shared control: of the actions that needed a wrist rotation, the unit did it "
            f"by itself in {100 * frac:.0f} %."
        )
    md.append(f"Simulated in {elapsed_s:.0f} s of wall time.")
    (out / "table.md").write_text("\n".join(md) + "\n")
    return summary


def resolve_recognizer(
    run: Path | None, checkpoints: Path, model: str, mc_samples: int, backbone: Path | None
) -> tuple[Recognizer, str]:
    """The recognizer of ``run``, else the shipped one; ``UserError`` when neither exists."""
    from models.inference.recognizer import load_recognizer

    if run is not None:
        run_dir = Path(run)
        if not (run_dir / "config.json").is_file():
            raise UserError(
                f"{run_dir} is not a trained run (no config.json); "
                f"pass a folder made by grasp train"
            )
    else:
        run_dir = Path(checkpoints) / model
        if not (run_dir / "config.json").is_file():
            raise UserError(
                f"no shipped {model} recognizer in {run_dir}, and no --run given: the simulated "
                f"study needs a trained recognizer; pass --run DIR (a run made by grasp train)"
            )
    bb = None
    if backbone is not None:
        from models.backbone.extractor import Backbone
        from models.inference.checkpoint import load_run

        cfg = load_run(run_dir).config
        bb = Backbone.load(backbone, input_size=cfg.input_size)
    try:
        rec = load_recognizer(run_dir, backbone=bb, T=mc_samples)
    except UserError:
        raise
    except Exception as e:
        raise UserError(f"cannot load the recognizer of {run_dir}: {e}") from e
    return rec, str(run_dir)


def recognizer_input_size(recognizer: Recognizer, default: int = 224) -> int:
    """The backbone input size of a recognizer (what the console renders it), else ``default``."""
    run = getattr(recognizer, "run", None)
    size = getattr(getattr(run, "config", None), "input_size", None)
    return int(size) if isinstance(size, int) and 16 <= size <= 256 else default


def simulate_study(
    cfg: SimConfig, recognizer: Recognizer, out: Path, *, run: str = "?", progress: bool = True
) -> dict[str, Any]:
    """Run the simulated study into ``out`` (must not hold one already)."""
    from tqdm import tqdm

    if cfg.image_size is None:
        cfg.image_size = recognizer_input_size(recognizer)
    cfg.validate()
    out = Path(out)
    if (out / "study.db").exists():
        raise UserError(f"{out} already holds a simulated study; pick another --out")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_json(), indent=2))
    t0 = time.perf_counter()
    sim = Simulation(cfg, recognizer, out)
    quiet = _QuietSkipAhead()
    arm_log = logging.getLogger("hardware.sim_arm")
    arm_log.addFilter(quiet)
    try:
        total = cfg.participants * cfg.max_sessions
        with tqdm(total=total, desc="sessions", unit="session", disable=not progress) as bar:
            sim.run(progress=lambda: bar.update(1))
        return write_outputs(sim, out, elapsed_s=time.perf_counter() - t0, run=run)
    finally:
        arm_log.removeFilter(quiet)
        sim.close()
