"""Offline pretraining of the default backbone on sim renders from a wide distribution.

The paper's MobileNetV2 was pretrained on ImageNet; nothing can be downloaded here, so the
project's default backbone is trained from scratch on images that ``sim.wide.sample_wide``
renders: random objects, textures, lighting and poses from a distribution *wider* than the
grasping task, which leaves out the held-out background and the undefined targets (so the
backbone has never seen what the evaluation holds out). The classifier predicts the wide
sampler's classes; only the pooled 1280-d features are used downstream.

Training: AdamW with a linear warm-up then cosine decay, label smoothing 0.1, batch-wise
augmentation on the CPU (random crops rescaled to the input size, horizontal flips,
brightness/contrast/saturation jitter), a held-out validation split, and the weights of the
best validation epoch kept. Everything random comes from ``seed``: the same seed, data and
thread count give the same checkpoint. Pixels are scaled to [0, 1] with no further
normalisation (the paper's preprocessing), and the checkpoint records that.
"""

from __future__ import annotations

import json
import logging
import math
import platform
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from core.atomic import write_bytes_atomic, write_json_atomic
from core.errors import UserError
from models.backbone.mobilenetv2 import mobilenet_v2
from models.backbone.pretrain_config import PretrainConfig
from models.backbone.weights import save_checkpoint

log = logging.getLogger(__name__)

# (n, seed, size) -> (images uint8 (n, S, S, 3), labels int (n,), class names)
Sampler = Callable[[int, int, int], tuple[np.ndarray, np.ndarray, list[str]]]


def wide_sampler(
    n: int, seed: int, size: int, progress: bool = True
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Render ``n`` images with ``sim.wide.sample_wide`` (the default data source)."""
    try:
        from sim.wide import sample_wide
    except ImportError as e:
        raise UserError(
            "the wide-distribution renderer (sim.wide) is not available; it is needed to "
            "pretrain the backbone offline. Alternatively import ImageNet weights with "
            "`grasp weights import FILE`"
        ) from e
    images, labels, names = sample_wide(n, seed, size=size, progress=progress)
    return np.asarray(images), np.asarray(labels), list(names)


def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Batch augmentation of float (N, 3, S, S) images in [0, 1]; returns a new tensor.

    One affine resampling for the whole batch (a random square crop of 65–100 % of the
    area, rescaled to S, mirrored with probability 1/2), then per-image brightness,
    contrast and saturation jitter.
    """
    n = x.shape[0]
    side = torch.sqrt(torch.empty(n).uniform_(0.65, 1.0, generator=gen))
    centre = (torch.rand(n, 2, generator=gen) * 2.0 - 1.0) * (1.0 - side)[:, None]
    flip = torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0] = side * flip
    theta[:, 1, 1] = side
    theta[:, :, 2] = centre
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)
    bright = torch.empty(n, 1, 1, 1).uniform_(0.7, 1.3, generator=gen)
    contrast = torch.empty(n, 1, 1, 1).uniform_(0.7, 1.3, generator=gen)
    sat = torch.empty(n, 1, 1, 1).uniform_(0.6, 1.4, generator=gen)
    out = out * bright
    mean = out.mean(dim=(1, 2, 3), keepdim=True)
    out = (out - mean) * contrast + mean
    gray = out.mean(dim=1, keepdim=True)
    out = (out - gray) * sat + gray
    return out.clamp_(0.0, 1.0)


def _to_float(images: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255.0


def _evaluate(net: torch.nn.Module, images: np.ndarray, labels: np.ndarray, batch: int) -> float:
    net.eval()
    correct = 0
    with torch.inference_mode():
        for i in range(0, len(images), batch):
            logits = net(_to_float(images[i : i + batch]))
            correct += int((logits.argmax(1).numpy() == labels[i : i + batch]).sum())
    return correct / max(1, len(images))


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (train, val) index split; at least one image in each."""
    perm = np.random.default_rng(seed + 7919).permutation(n)
    n_val = min(n - 1, max(1, round(n * val_fraction)))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def pretrain(
    out: Path,
    config: PretrainConfig,
    *,
    sampler: Sampler | None = None,
    card: Path | None = None,
    command: str | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Render data, train MobileNetV2, write the checkpoint, its JSON sidecar and card.

    Returns the record written to the sidecar (``<out>.json``). ``out`` is replaced only
    when ``overwrite`` is set; nothing is written until training has finished.
    """
    config.check()
    out = Path(out)
    if out.exists() and not overwrite:
        raise UserError(f"{out} exists; pass --overwrite to replace it")
    sample = sampler or wide_sampler
    threads = config.threads or torch.get_num_threads()
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        return _pretrain(out, config, sample, card, command, progress, threads)
    finally:
        torch.set_num_threads(prev_threads)


def _pretrain(
    out: Path,
    config: PretrainConfig,
    sample: Sampler,
    card: Path | None,
    command: str | None,
    progress: bool,
    threads: int,
) -> dict[str, Any]:
    t_start = time.perf_counter()
    log.info("rendering %d wide-distribution images at %d px", config.images, config.size)
    if sample is wide_sampler:
        images, labels, class_names = wide_sampler(
            config.images, config.seed, config.size, progress=progress
        )
    else:
        images, labels, class_names = sample(config.images, config.seed, config.size)
    t_data = time.perf_counter() - t_start
    if images.ndim != 4 or images.shape[1:] != (config.size, config.size, 3):
        raise UserError(
            f"the sampler returned images of shape {images.shape}, expected "
            f"(n, {config.size}, {config.size}, 3)"
        )
    if images.dtype != np.uint8:
        raise UserError(f"the sampler returned {images.dtype} images, expected uint8")
    labels = labels.astype(np.int64)
    k = len(class_names)
    if k < 2 or labels.min() < 0 or labels.max() >= k:
        raise UserError(f"the sampler's labels do not index its {k} class names")
    tr_idx, va_idx = split_indices(len(images), config.val_fraction, config.seed)
    x_tr, y_tr = images[tr_idx], labels[tr_idx]
    x_va, y_va = images[va_idx], labels[va_idx]

    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    shuffle_rng = np.random.default_rng(config.seed)
    net = mobilenet_v2(num_classes=k)
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for p in net.parameters():
        (decay if p.ndim > 1 else no_decay).append(p)
    opt = torch.optim.AdamW(
        [
            {"params": decay, "weight_decay": config.weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ],
        lr=config.lr,
    )
    steps_per_epoch = max(1, len(x_tr) // config.batch)
    total = steps_per_epoch * config.epochs
    warmup = max(1, round(total * config.warmup_fraction))

    def lr_at(step: int) -> float:
        if step < warmup:
            return config.lr * (step + 1) / warmup
        t = (step - warmup) / max(1, total - warmup)
        return config.lr * 0.5 * (1.0 + math.cos(math.pi * t))

    history: list[dict[str, float]] = []
    best_acc, best_epoch = -1.0, 0
    best_state: dict[str, torch.Tensor] = {}
    step = 0
    stopped_early = False
    t_train = time.perf_counter()
    bar = tqdm(total=total, desc="pretrain", unit="step", disable=not progress)
    for epoch in range(config.epochs):
        net.train()
        order = shuffle_rng.permutation(len(x_tr))
        loss_sum, correct, seen = 0.0, 0, 0
        for b in range(steps_per_epoch):
            idx = np.sort(order[b * config.batch : (b + 1) * config.batch])
            x = augment(_to_float(x_tr[idx]), gen).contiguous(memory_format=torch.channels_last)
            y = torch.from_numpy(y_tr[idx])
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            logits = net(x)
            loss = F.cross_entropy(logits, y, label_smoothing=config.label_smoothing)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            loss_sum += float(loss.detach()) * len(idx)
            correct += int((logits.argmax(1) == y).sum())
            seen += len(idx)
            bar.update(1)
            bar.set_postfix(epoch=epoch + 1, loss=f"{loss_sum / seen:.3f}")
        val_acc = _evaluate(net, x_va, y_va, 2 * config.batch)
        rec = {
            "epoch": epoch + 1,
            "train_loss": loss_sum / max(1, seen),
            "train_acc": correct / max(1, seen),
            "val_acc": val_acc,
            "elapsed_s": time.perf_counter() - t_train,
        }
        history.append(rec)
        log.info(
            "epoch %d/%d: train loss %.3f acc %.3f, val acc %.3f (%.0f s)",
            epoch + 1,
            config.epochs,
            rec["train_loss"],
            rec["train_acc"],
            val_acc,
            rec["elapsed_s"],
        )
        if val_acc > best_acc:
            best_acc, best_epoch = val_acc, epoch + 1
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if config.stop_after is not None and epoch + 1 >= config.stop_after:
            stopped_early = epoch + 1 < config.epochs
            break
        if config.max_minutes is not None and rec["elapsed_s"] > 60 * config.max_minutes:
            log.warning(
                "time budget of %.1f min reached after epoch %d", config.max_minutes, epoch + 1
            )
            stopped_early = epoch + 1 < config.epochs
            break
    bar.close()
    train_s = time.perf_counter() - t_train

    counts = np.bincount(labels, minlength=k)
    record: dict[str, Any] = {
        "kind": "backbone-pretrain",
        "command": command,
        "config": asdict(config),
        "threads": threads,
        "data": {
            "source": "sim.wide.sample_wide" if sample is wide_sampler else "custom sampler",
            "images": len(images),
            "train_images": len(x_tr),
            "val_images": len(x_va),
            "class_names": list(class_names),
            "class_counts": [int(c) for c in counts],
            "render_s": round(t_data, 1),
        },
        "val_acc": best_acc,
        "best_epoch": best_epoch,
        "chance_acc": float(counts.max() / counts.sum()),
        "stopped_early": stopped_early,
        "history": history,
        "train_s": round(train_s, 1),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    ck = save_checkpoint(
        out,
        best_state,
        input_size=config.size,
        class_names=list(class_names),
        normalize=None,
        meta={
            "source": "pretrain",
            "seed": config.seed,
            "val_acc": best_acc,
            "command": command,
        },
    )
    record["digest"] = ck.digest
    write_json_atomic(sidecar_path(out), record)
    if card is not None:
        write_bytes_atomic(card, render_card(record, out).encode())
    return record


def sidecar_path(out: Path) -> Path:
    return Path(out).with_suffix(".json")


def render_card(record: dict[str, Any], out: Path) -> str:
    """The model card (Markdown) for a pretraining record."""
    cfg = record["config"]
    data = record["data"]
    rows = "\n".join(
        f"| {h['epoch']} | {h['train_loss']:.3f} | {h['train_acc']:.3f} | {h['val_acc']:.3f} "
        f"| {h['elapsed_s']:.0f} |"
        for h in record["history"]
    )
    names = ", ".join(data["class_names"])
    threads = f"{record['threads']} CPU thread" + ("" if record["threads"] == 1 else "s")
    return f"""# Backbone model card: `{Path(out).name}`

MobileNetV2 (width 1.0, torchvision-compatible keys) pretrained **from scratch, offline** by
`grasp pretrain` on simulated renders, because ImageNet weights cannot be downloaded here.
Use it as a frozen feature extractor: the pooled 1280-d features feed the recognition heads.
Files: `{Path(out).name}` (checkpoint; kernels stored float16),
`{sidecar_path(out).name}` (this record as JSON).

## Data
- Source: {data["source"]} — random objects, textures, lighting and poses from a wider
  distribution than the grasping task; the held-out background and the undefined targets
  are excluded by the sampler.
- {data["images"]} images ({data["train_images"]} train / {data["val_images"]} validation,
  seeded split) at {cfg["size"]}×{cfg["size"]}, rendered in {data["render_s"]} s.
- {len(data["class_names"])} classes: {names}.
- Per-class counts: {data["class_counts"]}.

## Training
- Command: `{record["command"]}`
- Reproduce: `{record.get("reproduce") or record["command"]}`
- Seed {cfg["seed"]}; {cfg["epochs"]} epochs, batch {cfg["batch"]}, AdamW lr {cfg["lr"]}
  (warm-up {cfg["warmup_fraction"]:.0%}, cosine decay), weight decay {cfg["weight_decay"]},
  label smoothing {cfg["label_smoothing"]}; augmentation: random crops (65–100 % area),
  horizontal flips, brightness/contrast/saturation jitter.
- Preprocessing: pixels scaled to [0, 1], no mean/std normalisation (as in the paper).
- {threads}, {record["train_s"]:.0f} s of training;
  torch {record["torch"]}, Python {record["python"]}; created {record["created"]}.

## Results
- Best validation accuracy **{record["val_acc"]:.3f}** at epoch {record["best_epoch"]}
  (majority-class chance {record["chance_acc"]:.3f}); those weights are the ones saved.
{_stopped_line(record)}

| epoch | train loss | train acc | val acc | elapsed s |
|---|---|---|---|---|
{rows}

## Limits
Trained on renders only: expect weaker features on real camera images than ImageNet
weights give. For real-world use import torchvision's ImageNet weights with
`grasp weights import FILE` (see docs/backbone.md).
"""


def _stopped_line(record: dict[str, Any]) -> str:
    if not record["stopped_early"]:
        return ""
    done, planned = len(record["history"]), record["config"]["epochs"]
    return (
        f"- Stopped after epoch {done} of the {planned}-epoch schedule (time budget or "
        "--stop-after); the learning rate had not fully decayed."
    )


def command_line() -> str:
    return "grasp " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def load_record(out: Path) -> dict[str, Any]:
    p = sidecar_path(out)
    try:
        rec: dict[str, Any] = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{p}: cannot read the pretraining record ({e})") from e
    return rec
