"""``grasp bench experiment``: wall time of one experiment run locally vs as Ray tasks.

Each repetition runs the same experiment (a preset, ``--seeds``, random backbone weights so
that no checkpoint is needed) from nothing into a fresh folder, once in this process
(:class:`~models.experiment.executor.LocalExecutor`) and once on Ray, alternating, and checks that
both give the same metrics. The Ray instance is started once before the timed runs (its
start-up is reported apart); with ``--ray ADDRESS`` an existing cluster is used instead.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from models.bench.recognizer import machine_info

__all__ = ["bench_experiment", "format_experiment"]


def _numbers(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_text())
    return {k: v for k, v in doc.items() if k not in ("run", "reports")}


def bench_experiment(
    *,
    preset: str = "tiny",
    seeds: tuple[int, ...] = (0, 1),
    repeats: int = 2,
    ray_address: str | None = None,
    cpus: int | None = None,
    workdir: Path | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Time ``repeats`` local and Ray runs of the experiment; return the numbers."""
    from models.experiment.executor import LocalExecutor, RayExecutor, import_ray
    from models.experiment.pipeline import EXPERIMENT_PRESETS, run_seeds

    ray = import_ray()
    n_cpus = int(cpus or os.cpu_count() or 1)
    t0 = time.perf_counter()
    if ray_address is None:
        ray.init(
            num_cpus=n_cpus,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            log_to_driver=False,
            configure_logging=False,
        )
        executor = RayExecutor()
    else:
        executor = RayExecutor(ray_address)
    start_s = time.perf_counter() - t0
    cluster_cpus = float(ray.cluster_resources().get("CPU", 0))
    local_s: list[float] = []
    ray_s: list[float] = []
    same = True
    with tempfile.TemporaryDirectory(dir=workdir, prefix="bench-experiment-") as tmp:
        try:
            for i in range(repeats):
                outs = {}
                for name, ex, times in (
                    ("local", LocalExecutor(), local_s),
                    ("ray", executor, ray_s),
                ):
                    out = Path(tmp) / f"{name}-{i}"
                    t = time.perf_counter()
                    run_seeds(
                        EXPERIMENT_PRESETS[preset],
                        out,
                        list(seeds),
                        backbone="random",
                        progress=progress,
                        executor=ex,
                    )
                    times.append(time.perf_counter() - t)
                    outs[name] = out
                same = same and all(
                    _numbers(outs["local"] / f"seed-{s}" / "metrics.json")
                    == _numbers(outs["ray"] / f"seed-{s}" / "metrics.json")
                    for s in seeds
                )
        finally:
            ray.shutdown()
    local_med, ray_med = statistics.median(local_s), statistics.median(ray_s)
    return {
        "preset": preset,
        "seeds": list(seeds),
        "repeats": repeats,
        "machine": machine_info(n_cpus),
        "ray": {"address": ray_address or "local", "cpus": cluster_cpus, "start_s": start_s},
        "local_s": local_s,
        "ray_s": ray_s,
        "speedup": local_med / ray_med if ray_med > 0 else float("nan"),
        "same_metrics": same,
    }


def format_experiment(res: dict[str, Any]) -> str:
    seeds = ",".join(str(s) for s in res["seeds"])
    lines = [
        f"experiment --preset {res['preset']} --seeds {seeds} --backbone random, "
        f"{res['repeats']} repetitions",
        f"  local (this process)      : {', '.join(f'{t:.1f}' for t in res['local_s'])} s",
        f"  ray ({res['ray']['cpus']:.0f} CPUs, start-up "
        f"{res['ray']['start_s']:.1f} s): {', '.join(f'{t:.1f}' for t in res['ray_s'])} s",
        f"  speed-up (median local / median ray): {res['speedup']:.2f}×",
        f"  same metrics: {'yes' if res['same_metrics'] else 'NO'}",
    ]
    return "\n".join(lines)
