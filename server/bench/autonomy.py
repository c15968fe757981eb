"""``grasp bench autonomy``: the effect of the autonomy's hysteresis and dwell settings on
a scripted run, in the simulation.

Each setting (hysteresis h, dwell n) runs the same scripted run: ``reaches`` human-like
reaches (``sim.trajectories.human_trial``, seeded) to random defined objects on the
simulated arm (MuJoCo renders of the forearm camera), the shipped recognizer, the real
:class:`~server.control.loop.ControlLoop` and
:class:`~server.control.wrist.WristControlUnit` (θ = ``threshold``) on a simulated
clock at ``rate_hz``, with no operator input. Per setting it reports:

* wrong turns: how often the unit started acting on a target other than the one
  reached for (the wrist is sent to a wrong grasp angle);
* reaches ending on the wrong angle;
* time to the correct turn: from reach start to the first tick the unit acts on the
  right target (median and max over the reaches where it did), and how many never did;
* flicker: active ↔ holding changes per reach.

The recognizer is reloaded with the same seed for each setting, so every setting sees
the same trajectories and starts from the same random state.
"""

from __future__ import annotations

import logging
import statistics
from pathlib import Path
from typing import Any

import numpy as np

from server.wire.protocol import ModelName

log = logging.getLogger(__name__)

DEFAULT_SETTINGS: tuple[tuple[float, int], ...] = ((0.0, 1), (0.05, 1), (0.0, 3), (0.05, 3))


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _one_setting(
    hysteresis: float,
    dwell: int,
    *,
    plan: list[int],
    seed: int,
    threshold: float,
    rate_hz: float,
    image_size: int,
    run_dir: Path,
) -> dict[str, Any]:
    from hardware.config import SimArmConfig
    from hardware.sim_arm import SimArm
    from models.inference.recognizer import load_recognizer
    from server.control.loop import ControlLoop
    from server.control.wrist import AutonomyState, WristConfig, WristControlUnit
    from sim.scene import DEFINED_TARGETS
    from sim.trajectories import N_SEATS, human_trial

    clock = _Clock()
    cfg = SimArmConfig(width=image_size, height=image_size, fps=rate_hz)
    arm = SimArm(cfg, clock=clock)
    perm = list(cfg.permutation)
    angles = {i: float(t.grasp_angle_deg) for i, t in enumerate(DEFINED_TARGETS)}
    recognizer = load_recognizer(run_dir, seed=seed)
    wrong_turns = wrong_final = never = flicker = 0
    correct_s: list[float] = []
    dt = 1.0 / rate_hz
    try:
        for i, target in enumerate(plan):
            unit = WristControlUnit(
                WristConfig(
                    threshold=threshold,
                    hysteresis=hysteresis,
                    dwell_frames=dwell,
                    grasp_angles=angles,
                )
            )
            loop = ControlLoop(arm.camera, arm.bus, recognizer, unit, rate_hz=rate_hz, clock=clock)
            for _ in range(int(rate_hz)):  # settle the wrist at 0° between reaches
                loop.run_once()
                clock.now += dt
            rng = np.random.default_rng([seed, i])
            seat = int(rng.integers(N_SEATS))
            traj = human_trial(perm.index(target), rng, seat=seat, fps=rate_hz)
            arm.start_reach(traj)
            loop.request_reset()
            t0 = clock.now
            acting: int | None = None
            last_state: AutonomyState | None = None
            found: float | None = None
            while True:
                tick = loop.run_once()
                clock.now += dt
                st = tick.autonomy
                if st.state is AutonomyState.ACTIVE:
                    if st.target != acting and st.target != target:
                        wrong_turns += 1
                    if st.target == target and found is None:
                        found = tick.t - t0
                    acting = st.target
                if {last_state, st.state} == {AutonomyState.ACTIVE, AutonomyState.HOLDING}:
                    flicker += 1
                last_state = st.state
                if not arm.reach_active:
                    break
            if found is None:
                never += 1
            else:
                correct_s.append(found)
            if abs(unit.command.wrist_deg - angles[target]) > 1e-6:
                wrong_final += 1
            loop.close_devices()
    finally:
        arm.close()
    n = len(plan)
    return {
        "hysteresis": hysteresis,
        "dwell_frames": dwell,
        "reaches": n,
        "wrong_turns": wrong_turns,
        "wrong_final_angle": wrong_final,
        "never_correct": never,
        "correct_turn_s_median": statistics.median(correct_s) if correct_s else None,
        "correct_turn_s_max": max(correct_s) if correct_s else None,
        "flicker_per_reach": flicker / n,
    }


def run_autonomy_bench(
    *,
    reaches: int = 12,
    seed: int = 0,
    settings: tuple[tuple[float, int], ...] = DEFAULT_SETTINGS,
    threshold: float = 0.5,
    rate_hz: float = 30.0,
    image_size: int = 224,
    checkpoints: Path | None = None,
    model: ModelName = "bmlp",
) -> dict[str, Any]:
    from server.runtime.assembly import shipped_run_dir
    from server.settings import DEFAULT_CHECKPOINTS
    from sim.scene import DEFINED_TARGETS

    run_dir = shipped_run_dir(checkpoints or DEFAULT_CHECKPOINTS, model)
    rng = np.random.default_rng([seed, 99])
    plan = [int(x) for x in rng.integers(len(DEFINED_TARGETS), size=reaches)]
    rows = [
        _one_setting(
            h,
            n,
            plan=plan,
            seed=seed,
            threshold=threshold,
            rate_hz=rate_hz,
            image_size=image_size,
            run_dir=run_dir,
        )
        for h, n in settings
    ]
    return {
        "model": model,
        "threshold": threshold,
        "rate_hz": rate_hz,
        "seed": seed,
        "plan": [DEFINED_TARGETS[k].name for k in plan],
        "settings": rows,
    }


def format_report(r: dict[str, Any]) -> str:
    def s(x: float | None) -> str:
        return "-" if x is None else f"{x:.2f}"

    lines = [
        f"autonomy benchmark: {len(r['plan'])} scripted reaches (seed {r['seed']}), "
        f"{r['model']}, θ = {r['threshold']:g}, {r['rate_hz']:g} Hz simulated",
        f"{'h':>5} {'dwell':>5} {'wrong turns':>11} {'wrong end':>9} {'never':>5} "
        f"{'correct s p50':>13} {'max':>5} {'flicker/reach':>13}",
    ]
    for x in r["settings"]:
        lines.append(
            f"{x['hysteresis']:>5.2f} {x['dwell_frames']:>5d} {x['wrong_turns']:>11d} "
            f"{x['wrong_final_angle']:>9d} {x['never_correct']:>5d} "
            f"{s(x['correct_turn_s_median']):>13} {s(x['correct_turn_s_max']):>5} "
            f"{x['flicker_per_reach']:>13.1f}"
        )
    return "\n".join(lines)
