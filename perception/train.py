"""Training loops of the lane net and the pillar detector, and checkpoint I/O.

Both loops use Adam with a one-cycle learning-rate schedule (cosine annealing after a 10 % warm-up),
shuffle with a seeded ``torch.Generator`` and ``numpy`` generator (same seed → same model on the
same thread count), and report the mean loss of every epoch. Checkpoints are dictionaries of
tensors and plain Python values — ``{"kind", "config", "state_dict", "meta"}`` — written atomically
and read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from cavshield.perception.data import Frame, atomic_write
from cavshield.perception.detector import (
    Detector,
    DetectorConfig,
    PointPillars,
    Targets,
    assign_targets,
    collate_pillars,
    detection_loss,
    make_anchors,
)
from cavshield.perception.voxel import voxelize


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings shared by both models."""

    epochs: int = 10
    """Passes over the training frames."""
    batch_size: int = 4
    """Frames per step."""
    lr: float = 2e-3
    """Peak learning rate of the one-cycle schedule."""
    weight_decay: float = 1e-4
    """Adam L2 weight decay."""
    seed: int = 0
    """Seed of the initialisation and the shuffling."""
    threads: int = 1
    """``torch.set_num_threads`` during training (the CPU is shared)."""

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("TrainConfig.epochs and batch_size must be >= 1")
        if self.lr <= 0 or self.weight_decay < 0:
            raise ValueError("TrainConfig.lr must be > 0 and weight_decay >= 0")
        if self.threads < 1:
            raise ValueError(f"TrainConfig.threads must be >= 1, got {self.threads}")


def one_cycle(step: int, total: int, warmup: float = 0.1) -> float:
    """Learning-rate factor: linear warm-up over ``warmup`` of the steps, then cosine to 1 %."""
    w = max(1, int(warmup * total))
    if step < w:
        return (step + 1) / w
    progress = (step - w) / max(1, total - w)
    return 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * progress))


def run_epochs(
    model: torch.nn.Module,
    n_items: int,
    loss_of_batch: Callable[[np.ndarray], torch.Tensor],
    config: TrainConfig,
    progress: bool = False,
    desc: str = "train",
    extra_loss: Callable[[], torch.Tensor] | None = None,
    after_step: Callable[[int], None] | None = None,
) -> list[float]:
    """Generic seeded training loop; returns the mean loss of every epoch.

    ``loss_of_batch(indices)`` computes the loss of a batch of item indices; ``extra_loss`` (e.g. the
    ADMM proximal term) is added to every step; ``after_step(step)`` runs after each update.
    """
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        return _run_epochs(model, n_items, loss_of_batch, config, progress, desc, extra_loss, after_step)
    finally:
        torch.set_num_threads(previous_threads)


def _run_epochs(model, n_items, loss_of_batch, config, progress, desc, extra_loss, after_step) -> list[float]:
    rng = np.random.default_rng(config.seed)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = max(1, math.ceil(n_items / config.batch_size))
    total = steps_per_epoch * config.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: one_cycle(s, total))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, unit="step")
    history = []
    step = 0
    for _ in range(config.epochs):
        model.train()
        order = rng.permutation(n_items)
        losses = []
        for k in range(steps_per_epoch):
            idx = order[k * config.batch_size : (k + 1) * config.batch_size]
            if len(idx) == 0:
                continue
            loss = loss_of_batch(idx)
            if extra_loss is not None:
                loss = loss + extra_loss()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            opt.step()
            sched.step()
            if after_step is not None:
                after_step(step)
            step += 1
            losses.append(float(loss.detach()))
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
        history.append(float(np.mean(losses)))
    if bar is not None:
        bar.close()
    return history


@dataclasses.dataclass
class DetectionBatcher:
    """Voxelised frames and cached anchor targets of a detection training set."""

    frames: Sequence[Frame]
    config: DetectorConfig

    def __post_init__(self) -> None:
        anchors = make_anchors(self.config)
        p = self.config.pillars
        self.pillars = [voxelize(f.cloud, p) for f in self.frames]
        self.targets = []
        for f in self.frames:
            t = assign_targets(anchors, f.scene.boxes, f.box_points)
            pos = np.flatnonzero(t.labels == 1)
            self.targets.append((t.labels, pos, t.codes[pos], t.direction[pos]))

    def targets_of(self, i: int) -> Targets:
        labels, pos, codes, direction = self.targets[i]
        c = np.zeros((len(labels), 7), np.float32)
        d = np.zeros(len(labels), np.int64)
        c[pos] = codes
        d[pos] = direction
        return Targets(labels, c, d)

    def loss(self, model: PointPillars, idx: np.ndarray) -> torch.Tensor:
        out = model(*collate_pillars([self.pillars[i] for i in idx], self.config))
        return detection_loss(out, [self.targets_of(i) for i in idx])[0]


def train_detector(
    frames: Sequence[Frame],
    config: DetectorConfig = DetectorConfig(),
    train: TrainConfig = TrainConfig(),
    progress: bool = False,
    model: PointPillars | None = None,
) -> tuple[Detector, list[float]]:
    """Train (or fine-tune ``model``) a pillar detector on frames with LIDAR clouds."""
    if not frames or frames[0].cloud is None:
        raise ValueError("train_detector needs frames with LIDAR clouds")
    torch.manual_seed(train.seed)
    net = model if model is not None else PointPillars(config)
    batcher = DetectionBatcher(frames, config)
    history = run_epochs(net, len(frames), lambda idx: batcher.loss(net, idx), train, progress, "detector")
    flush_denormal_weights(net)
    net.eval()
    return Detector(config, net), history


# ----------------------------------------------------------------------------------------------
# Checkpoints


def save_checkpoint(path: Path, kind: str, config_dict: dict, model: torch.nn.Module, meta: dict) -> None:
    """Write ``{"kind", "config", "state_dict", "meta"}`` atomically to ``path``."""
    payload = {"kind": kind, "config": config_dict, "state_dict": model.state_dict(), "meta": meta}
    atomic_write(Path(path), lambda tmp: torch.save(payload, tmp))


def load_checkpoint(path: Path, kind: str) -> dict:
    """Read a checkpoint with ``weights_only=True``; wrong file or kind → ``ValueError``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"model file {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unpickling failure means "not a checkpoint"
        raise ValueError(f"{path} is not a cavshield perception checkpoint ({error})") from error
    if not isinstance(payload, dict) or "kind" not in payload or "state_dict" not in payload:
        raise ValueError(f"{path} is not a cavshield perception checkpoint")
    if payload["kind"] != kind:
        raise ValueError(f"{path} holds a {payload['kind']!r} model, expected {kind!r}")
    return payload


#: Weights smaller than this are set to 0: subnormal floats make CPU kernels many times slower (ADMM
#: and weight decay leave some behind). No output changes measurably. [-]
DENORMAL_LIMIT = 1e-30


@torch.no_grad()
def flush_denormal_weights(model: torch.nn.Module) -> int:
    """Zero every floating-point parameter / buffer entry with ``0 < |w| < DENORMAL_LIMIT``; returns the count."""
    n = 0
    for t in list(model.parameters()) + list(model.buffers()):
        if t.is_floating_point():
            tiny = (t.abs() < DENORMAL_LIMIT) & (t != 0)
            n += int(tiny.sum())
            t[tiny] = 0.0
    return n


def _tupleize(value):
    if isinstance(value, list):
        return tuple(_tupleize(v) for v in value)
    if isinstance(value, dict):
        return {k: _tupleize(v) for k, v in value.items()}
    return value


def _load_model(path: Path, kind: str, config_class, net_class):
    """``(config, net)`` rebuilt from a ``kind`` checkpoint, in eval mode; ``ValueError`` if incompatible."""
    payload = load_checkpoint(path, kind)
    try:
        config = config_class(**_tupleize(payload["config"]))
        net = net_class(config)
        net.load_state_dict(payload["state_dict"])
    except (TypeError, RuntimeError, KeyError) as error:
        raise ValueError(f"{path}: incompatible {kind} checkpoint ({error})") from error
    flush_denormal_weights(net)
    net.eval()
    return config, net


def load_detector(path: Path) -> Detector:
    """Rebuild a (possibly pruned) detector from its checkpoint."""
    return Detector(*_load_model(path, "detector", DetectorConfig, PointPillars))


def save_detector(path: Path, detector: Detector, meta: dict | None = None) -> None:
    save_checkpoint(path, "detector", detector.config.to_dict(), detector.model, meta or {})


# ----------------------------------------------------------------------------------------------
# Lane net

from cavshield.perception.lanes import LaneConfig, LaneDetector, LaneNet, lane_loss, lane_targets  # noqa: E402


@dataclasses.dataclass
class LaneBatcher:
    """Images (kept as uint8 to save memory) and row-anchor / segmentation targets of a lane training set."""

    frames: Sequence[Frame]
    config: LaneConfig

    def __post_init__(self) -> None:
        self.images = np.stack([(f.image * 255).round().astype(np.uint8) for f in self.frames])
        targets = [lane_targets(f.scene, self.config) for f in self.frames]
        self.labels = np.stack([t[0] for t in targets])
        self.seg = np.stack([t[1] for t in targets])

    def loss(self, model: LaneNet, idx: np.ndarray) -> torch.Tensor:
        # C-contiguous (the renderer's images are channels-last in memory; the CPU conv backward of a
        # channel-pruned net corrupts the heap on channels-last input in torch 2.13)
        images = torch.from_numpy(np.ascontiguousarray(self.images[idx], dtype=np.float32) / 255.0)
        return lane_loss(model, images, torch.from_numpy(self.labels[idx]), torch.from_numpy(self.seg[idx]))


def train_lanes(
    frames: Sequence[Frame],
    config: LaneConfig = LaneConfig(),
    train: TrainConfig = TrainConfig(batch_size=16),
    progress: bool = False,
) -> tuple[LaneDetector, list[float]]:
    """Train a lane net on frames with camera images."""
    if not frames or frames[0].image is None:
        raise ValueError("train_lanes needs frames with camera images")
    if frames[0].image.shape != (3, config.camera.height_px, config.camera.width_px):
        raise ValueError(
            f"images have shape {frames[0].image.shape}, the lane config expects "
            f"(3, {config.camera.height_px}, {config.camera.width_px})"
        )
    torch.manual_seed(train.seed)
    net = LaneNet(config)
    batcher = LaneBatcher(frames, config)
    history = run_epochs(net, len(frames), lambda idx: batcher.loss(net, idx), train, progress, "lanes")
    flush_denormal_weights(net)
    net.eval()
    return LaneDetector(config, net), history


def save_lanes(path: Path, lanes: LaneDetector, meta: dict | None = None) -> None:
    save_checkpoint(path, "lanes", lanes.config.to_dict(), lanes.model, meta or {})


def load_lanes(path: Path) -> LaneDetector:
    """Rebuild a lane net from its checkpoint."""
    return LaneDetector(*_load_model(path, "lanes", LaneConfig, LaneNet))
