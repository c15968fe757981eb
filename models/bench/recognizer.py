"""Latency benchmarks of the per-frame recognition path (``grasp bench ...``).

``bench_recognizer`` times one frame at a time through the whole path the console runs —
preprocess, backbone, T-sample head, calibration — with a recognizer from
``models.inference.recognizer`` (a trained run, or an untrained head of the right shape: speed does
not depend on the weights) and reports p50/p95 per stage. ``bench_backbone`` sweeps input
sizes and runtimes for the backbone alone, including the plain PyTorch forward the fast
path is meant to beat. Numbers depend on the machine and on what else runs on it; the
result records the CPU, thread count and load average.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from core.errors import UserError
from core.frame import Frame
from models.backbone.extractor import Backbone, default_threads
from models.backbone.mobilenetv2 import mobilenet_v2
from models.backbone.weights import BackboneCheckpoint, load_checkpoint, state_digest
from models.catalog import DEFAULT_CHECKPOINT

log = logging.getLogger(__name__)

STAGES = ("preprocess", "backbone", "head", "calibration", "total")
# The paper's per-frame totals on a GTX 1080 Ti (Section IV-A): 14 ms MobileNetV2 +
# 1.7 ms BMLP (2.9 ms BGRU) + 0.7 ms calibration.
PAPER_TOTAL_MS = {"bmlp": 16.4, "bgru": 17.6}
HEAD_TARGET_MS = 1.5
#: The project's per-frame budget for the whole path at the paper's 224×224 input on a
#: 2-core CPU (docs/backbone.md); checked only at that size.
BUDGET_SIZE = 224
BUDGET_MS = {"bmlp": 6.0, "bgru": 6.5}


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


#: The CPU features that decide which fp32 and int8 kernels ONNX Runtime and PyTorch run.
SIMD_FLAGS = ("avx2", "fma", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "amx_int8")


def _cpu_flags() -> list[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return [f for f in SIMD_FLAGS if f in have]
    except OSError:
        pass
    return []


def machine_info(threads: int) -> dict[str, Any]:
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = []
    return {
        "cpu": _cpu_name(),
        "cpu_flags": _cpu_flags(),
        "cpus": os.cpu_count(),
        "threads": threads,
        "loadavg": load,
        "torch": torch.__version__,
    }


def stats(ms: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(ms, dtype=np.float64)
    return {
        "p50": float(np.percentile(a, 50)),
        "p95": float(np.percentile(a, 95)),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def untrained_checkpoint(size: int, seed: int = 0) -> BackboneCheckpoint:
    """A randomly initialised backbone (for timing when no trained one is available)."""
    torch.manual_seed(seed)
    net = mobilenet_v2(num_classes=10)
    sd = {k: v.detach().clone() for k, v in net.state_dict().items()}
    return BackboneCheckpoint(
        state_dict=sd,
        num_classes=10,
        input_size=size,
        meta={"source": "untrained (timing only)"},
        digest=state_digest(sd, {"untrained": seed}),
    )


def _backbone(
    path: Path | None, size: int, runtime: str, threads: int | None, spin: bool = False
) -> tuple[Backbone, str]:
    if path is None and not DEFAULT_CHECKPOINT.exists():
        log.warning("no default backbone checkpoint; timing an untrained one")
        ck, source = untrained_checkpoint(size), "untrained"
    else:
        p = DEFAULT_CHECKPOINT if path is None else Path(path)
        ck, source = load_checkpoint(p), str(p)
    bb = Backbone(ck, input_size=size, runtime=runtime, threads=threads, spin=spin)
    return bb, source


def _frames(n: int, height: int, width: int, seed: int) -> list[np.ndarray]:
    """Smooth random frames (colour gradients plus noise), like a camera gives."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    out = []
    for _ in range(n):
        a, b, c = rng.uniform(-1, 1, 3)
        base = 128 + 60 * np.sin(a * xx / 17 + b * yy / 23 + c)
        img = base[..., None] + rng.normal(0, 12, (height, width, 3))
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def _recognizer(model: str, run: Path | None, backbone: Backbone, T: int) -> Any:
    from models.inference.recognizer import BayesianRecognizer, load_recognizer

    if run is not None:
        return load_recognizer(Path(run), backbone=backbone, T=T)
    from models.inference.calibration import Calibrator
    from models.inference.checkpoint import Run, RunConfig
    from models.inference.heads import HeadSpec, build_head

    try:
        from sim.scene import DEFINED_TARGETS

        names = tuple(o.name for o in DEFINED_TARGETS)
    except ImportError:
        names = ("c0", "c1", "c2", "c3")
    spec = HeadSpec(kind=model, in_dim=backbone.feature_dim, num_classes=len(names))
    config = RunConfig(
        head=spec,
        class_names=names,
        feature_dim=backbone.feature_dim,
        backbone_id=backbone.id,
        input_size=backbone.input_size,
        T=T,
    )
    head = build_head(spec).eval()
    cal = Calibrator().eval() if spec.bayesian else None
    untrained = Run(dir=Path("untrained"), config=config, head=head, calibrator=cal)
    return BayesianRecognizer(untrained, backbone=backbone, T=T)


def bench_recognizer(
    *,
    size: int = 224,
    frames: int = 300,
    warmup: int = 30,
    model: str = "bmlp",
    run: Path | None = None,
    backbone_path: Path | None = None,
    runtime: str = "auto",
    T: int = 100,
    threads: int | None = None,
    frame_size: tuple[int, int] | None = None,
    spin: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Per-stage p50/p95 (ms) of the per-frame path, one frame at a time."""
    if frames < 1 or warmup < 0:
        raise UserError("--frames must be >= 1 and --warmup >= 0")
    if model not in PAPER_TOTAL_MS and run is None:
        raise UserError(f"--model {model!r}: choose bmlp or bgru (or give --run)")
    bb, bb_source = _backbone(backbone_path, size, runtime, threads, spin)
    h, w = frame_size if frame_size is not None else (size, size)
    imgs = _frames(min(frames + warmup, 64), h, w, seed=1)
    result: dict[str, Any] = {
        "benchmark": "recognizer",
        "size": size,
        "frame_shape": [h, w, 3],
        "runtime": bb.runtime,
        "backbone": bb_source,
        "backbone_id": bb.id,
        "T": T,
        "frames": frames,
        "spin": spin,
        "machine": machine_info(bb.threads),
    }
    try:
        rec = _recognizer(model, run, bb, T)
    except ImportError as e:
        log.warning(
            "models.inference.recognizer is not available (%s); timing the backbone only", e
        )
        rec = None
        result["missing"] = "head and calibration (models.inference.recognizer not importable)"
    times: dict[str, list[float]] = {s: [] for s in STAGES}
    n_total = frames + warmup
    bar = tqdm(total=n_total, desc="bench", unit="frame", disable=not progress)
    if rec is not None:
        result["model"] = rec.model_name
        result["run"] = str(run) if run is not None else "untrained head"
        rec.reset()
        for i in range(n_total):
            est = rec.step(Frame(rgb=imgs[i % len(imgs)], t=time.monotonic(), index=i))
            if i >= warmup:
                for s in STAGES:
                    times[s].append(float(est.latency_ms.get(s, float("nan"))))
            bar.update(1)
    else:
        for i in range(n_total):
            t0 = time.perf_counter()
            _, lat = bb.timed_features(imgs[i % len(imgs)])
            total = (time.perf_counter() - t0) * 1e3
            if i >= warmup:
                times["preprocess"].append(lat["preprocess"])
                times["backbone"].append(lat["backbone"])
                times["total"].append(total)
            bar.update(1)
    bar.close()
    result["stages"] = {s: stats(v) for s, v in times.items() if v}
    paper = PAPER_TOTAL_MS.get(str(result.get("model", model)))
    if paper is not None and rec is not None:
        p50 = result["stages"]["total"]["p50"]
        result["targets"] = {
            "paper_total_ms": paper,
            "beats_paper": p50 < paper,
            "half_paper_ms": paper / 2,
            "beats_half": p50 < paper / 2,
            "head_target_ms": HEAD_TARGET_MS,
            "head_ok": result["stages"]["head"]["p50"] <= HEAD_TARGET_MS,
        }
        budget = BUDGET_MS.get(str(result.get("model", model)))
        if budget is not None and int(result["size"]) == BUDGET_SIZE:
            result["targets"]["budget_ms"] = budget
            result["targets"]["within_budget"] = p50 <= budget
    return result


def _plain_torch_ms(size: int, reps: int, threads: int) -> list[float]:
    """The unoptimised reference: eval-mode PyTorch module, NCHW, no fusion."""
    net = mobilenet_v2().eval()
    prev = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        x = torch.rand(1, 3, size, size)
        out = []
        with torch.no_grad():
            for i in range(reps + 5):
                t0 = time.perf_counter()
                net.pooled_features(x)
                if i >= 5:
                    out.append((time.perf_counter() - t0) * 1e3)
        return out
    finally:
        torch.set_num_threads(prev)


def bench_backbone(
    *,
    sizes: tuple[int, ...] = (224, 160, 128, 96),
    runtimes: tuple[str, ...] = ("onnx", "torch", "torch-plain"),
    frames: int = 100,
    warmup: int = 10,
    backbone_path: Path | None = None,
    threads: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Backbone-only p50/p95 (ms) per input size and runtime, one frame at a time.

    At each size the runtimes take turns frame by frame, so that a change of load on the
    machine falls on all of them alike; each row's ``ratio`` is its p50 over the first
    runtime's p50 at that size, from the same minutes.
    """
    th = threads or default_threads()
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(sizes) * len(runtimes), desc="bench backbone", disable=not progress)
    for size in sizes:
        timed = [rt for rt in runtimes if rt != "torch-plain"]
        nets = {rt: _backbone(backbone_path, size, rt, th)[0] for rt in timed}
        imgs = _frames(8, size, size, seed=2)
        pre: dict[str, list[float]] = {rt: [] for rt in timed}
        net: dict[str, list[float]] = {rt: [] for rt in timed}
        for i in range(frames + warmup):
            for rt in timed:
                _, lat = nets[rt].timed_features(imgs[i % len(imgs)])
                if i >= warmup:
                    pre[rt].append(lat["preprocess"])
                    net[rt].append(lat["backbone"])
        at_size: list[dict[str, Any]] = []
        for rt in runtimes:
            row: dict[str, Any]
            if rt == "torch-plain":
                row = {
                    "size": size,
                    "runtime": rt,
                    "backbone": stats(_plain_torch_ms(size, frames, th)),
                }
            else:
                row = {
                    "size": size,
                    "runtime": rt,
                    "preprocess": stats(pre[rt]),
                    "backbone": stats(net[rt]),
                }
            at_size.append(row)
            bar.update(1)
        first = at_size[0]["backbone"]["p50"]
        for row in at_size:
            row["ratio"] = row["backbone"]["p50"] / first
        rows += at_size
    bar.close()
    return {"benchmark": "backbone", "rows": rows, "machine": machine_info(th)}


def format_recognizer(result: dict[str, Any]) -> str:
    lines = [
        f"recognizer {result.get('model', '-')} ({result.get('run', 'backbone only')}), "
        f"input {result['size']}×{result['size']}, runtime {result['runtime']}, "
        f"T={result['T']}, {result['frames']} frames, {result['machine']['threads']} threads",
        f"{'stage':<12} {'p50 ms':>8} {'p95 ms':>8}",
    ]
    for s, v in result["stages"].items():
        lines.append(f"{s:<12} {v['p50']:8.2f} {v['p95']:8.2f}")
    t = result.get("targets")
    if t:
        lines.append(
            f"total p50 vs paper {t['paper_total_ms']} ms: "
            f"{'beats' if t['beats_paper'] else 'MISSES'}; vs half ({t['half_paper_ms']:.1f} ms): "
            f"{'beats' if t['beats_half'] else 'misses'}; head ≤ {t['head_target_ms']} ms: "
            f"{'yes' if t['head_ok'] else 'NO'}"
        )
        if "budget_ms" in t:
            lines.append(
                f"per-frame budget at {BUDGET_SIZE} px (≤ {t['budget_ms']} ms): "
                f"{'met' if t['within_budget'] else 'MISSED'}"
            )
    if "missing" in result:
        lines.append(f"not timed: {result['missing']}")
    m = result["machine"]
    lines.append(f"machine: {m['cpu']}, load average {m['loadavg']}")
    return "\n".join(lines)


def format_backbone(result: dict[str, Any]) -> str:
    lines = [
        f"{'size':>5} {'runtime':<12} {'pre p50':>8} {'net p50':>8} {'net p95':>8} {'ratio':>6}"
    ]
    for r in result["rows"]:
        pre = r.get("preprocess", {}).get("p50")
        pre_s = f"{pre:8.2f}" if pre is not None else f"{'-':>8}"
        lines.append(
            f"{r['size']:>5} {r['runtime']:<12} {pre_s} {r['backbone']['p50']:8.2f} "
            f"{r['backbone']['p95']:8.2f} {r['ratio']:6.2f}"
        )
    m = result["machine"]
    lines.append(
        f"machine: {m['cpu']} ({' '.join(m.get('cpu_flags', [])) or 'no AVX2'}), "
        f"{m['threads']} threads, load average {m['loadavg']}"
    )
    lines.append("ratio: net p50 over the first runtime's at the same size, frames interleaved")
    return "\n".join(lines)
