"""Pillar-based 3D vehicle detector in the style of PointPillars (Lang et al., CVPR 2019).

Pipeline: :func:`cavshield.perception.voxel.voxelize` → **pillar feature net** (shared Linear + BatchNorm +
ReLU on the 9 point features, max over the points of each pillar) → **scatter** of the pillar
features to a pseudo-image ``(C, ny, nx)`` → **backbone** of three down-sampling blocks (3×3 conv,
stride 2, then 3×3 convs), each block's output **up-sampled** (transposed conv) to stride 2 and
concatenated → **SSD-style anchor head** (1×1 convs): per anchor a vehicle score, 7 box-regression
values (:mod:`cavshield.perception.boxes` coding) and 2 direction-bin logits.

Anchors: one vehicle size (4.8 × 1.95 × 1.55 m, centre 0.775 m above the ground) at two yaws (0,
π/2) at every cell of the stride-2 feature map. Target assignment (SECOND's fast matching): an anchor
is positive when the axis-aligned BEV IoU of its bounding rectangle with a ground-truth box is ≥ 0.6,
or when it is the best anchor of that box; negative when its best IoU is < 0.45; ignored in between
and near ground-truth boxes without any LIDAR point. Loss: sigmoid focal loss (α = 0.25, γ = 2) +
2 · smooth-L1 (β = 1/9) on the codes, the angle term as ``sin(θ_p − θ_t)`` + 0.2 · direction CE,
normalised by the number of positive anchors. Inference: sigmoid score > ``score_threshold``,
``pre_nms`` best, rotated-BEV NMS at ``nms_iou``.

The dense part (backbone + neck + head) is its own module :class:`DenseNet` so that channel pruning
(:mod:`cavshield.perception.prune`) can trace it with a plain pseudo-image; its per-layer widths live in
:class:`DetectorConfig` so that a pruned model can be rebuilt from its checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cavshield.perception import boxes as bx
from cavshield.perception.voxel import NUM_POINT_FEATURES, PillarConfig, Pillars, voxelize

#: Anchor vehicle size l, w, h and centre height (ego frame, ground at 0). [m]
ANCHOR_SIZE = (4.8, 1.95, 1.55)
ANCHOR_Z = 0.775
#: Anchor yaws. [rad]
ANCHOR_YAWS = (0.0, math.pi / 2)
#: Direction-bin offset (mmdetection3d's 0.7854): bins split at π/4 and 5π/4, away from the
#: freeway's typical yaw 0. [rad]
DIR_OFFSET = math.pi / 4
POS_IOU = 0.6
NEG_IOU = 0.45


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Architecture and inference settings; widths are per layer so that pruned models round-trip."""

    pillars: PillarConfig = dataclasses.field(default_factory=PillarConfig)
    """Voxelisation."""
    pfn_channels: int = 32
    """Pillar feature width = pseudo-image channels (paper 64)."""
    block_channels: tuple = ((32, 32), (64, 64), (128, 128))
    """Output widths of the convs of each down-sampling block (first conv of each has stride 2; paper 64/128/256)."""
    up_channels: tuple = (32, 32, 32)
    """Output widths of the up-sampling layers, one per block (paper 128 each)."""
    score_threshold: float = 0.2
    """Detections with a lower sigmoid score are dropped."""
    pre_nms: int = 100
    """Best-scoring anchors kept before NMS."""
    nms_iou: float = 0.3
    """Rotated BEV IoU above which NMS suppresses a lower-scoring box."""
    max_detections: int = 50
    """Most boxes returned per frame."""

    def __post_init__(self) -> None:
        if isinstance(self.pillars, dict):
            object.__setattr__(
                self,
                "pillars",
                PillarConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in self.pillars.items()}),
            )
        object.__setattr__(self, "block_channels", tuple(tuple(int(c) for c in b) for b in self.block_channels))
        object.__setattr__(self, "up_channels", tuple(int(c) for c in self.up_channels))
        if len(self.block_channels) != len(self.up_channels) or not self.block_channels:
            raise ValueError("DetectorConfig.block_channels and up_channels must have the same non-zero length")
        if any(len(b) < 1 or min(b) < 1 for b in self.block_channels) or min(self.up_channels) < 1:
            raise ValueError("DetectorConfig.block_channels/up_channels must be positive widths")
        if self.pfn_channels < 1:
            raise ValueError(f"DetectorConfig.pfn_channels must be >= 1, got {self.pfn_channels}")
        ny, nx = self.pillars.grid_shape
        if ny % (2 ** len(self.block_channels)) or nx % (2 ** len(self.block_channels)):
            raise ValueError("DetectorConfig: the pillar grid must be divisible by 2**len(block_channels)")
        if not 0.0 <= self.score_threshold < 1.0 or not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError("DetectorConfig.score_threshold must be in [0, 1) and nms_iou in [0, 1]")

    def to_dict(self) -> dict:
        """JSON/torch-safe dictionary (inverse: ``DetectorConfig(**d)``)."""
        return dataclasses.asdict(self)

    @property
    def feature_shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the stride-2 head map."""
        ny, nx = self.pillars.grid_shape
        return ny // 2, nx // 2

    @property
    def num_anchor_yaws(self) -> int:
        return len(ANCHOR_YAWS)


def make_anchors(config: DetectorConfig) -> np.ndarray:
    """Anchors (rows · cols · yaws, 7) in the order of the flattened head output."""
    rows, cols = config.feature_shape
    p = config.pillars
    cell = 2 * p.pillar_size
    x = p.x_range[0] + (np.arange(cols) + 0.5) * cell
    y = p.y_range[0] + (np.arange(rows) + 0.5) * cell
    yy, xx = np.meshgrid(y, x, indexing="ij")
    a = np.zeros((rows, cols, len(ANCHOR_YAWS), 7))
    a[..., 0] = xx[..., None]
    a[..., 1] = yy[..., None]
    a[..., 2] = ANCHOR_Z
    a[..., 3:6] = ANCHOR_SIZE
    a[..., 6] = np.asarray(ANCHOR_YAWS)
    return a.reshape(-1, 7)


def _conv_bn(cin: int, cout: int, stride: int) -> list:
    return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]


class DenseNet(nn.Module):
    """Backbone (down blocks) + neck (up-sampling, concat) + anchor head on a pseudo-image."""

    def __init__(self, config: DetectorConfig):
        super().__init__()
        cin = config.pfn_channels
        self.blocks = nn.ModuleList()
        self.ups = nn.ModuleList()
        for i, (widths, up) in enumerate(zip(config.block_channels, config.up_channels)):
            layers = []
            for j, w in enumerate(widths):
                layers += _conv_bn(cin, w, 2 if j == 0 else 1)
                cin = w
            self.blocks.append(nn.Sequential(*layers))
            factor = 2**i
            if factor == 1:
                upl = nn.Conv2d(cin, up, 1, bias=False)
            else:
                upl = nn.ConvTranspose2d(cin, up, factor, stride=factor, bias=False)
            self.ups.append(nn.Sequential(upl, nn.BatchNorm2d(up), nn.ReLU(inplace=True)))
        head_in = sum(config.up_channels)
        k = config.num_anchor_yaws
        self.cls = nn.Conv2d(head_in, k, 1)
        self.box = nn.Conv2d(head_in, k * 7, 1)
        self.dir = nn.Conv2d(head_in, k * 2, 1)
        nn.init.constant_(self.cls.bias, -math.log((1 - 0.01) / 0.01))  # prior 0.01 (focal loss)

    def backbone(self, canvas: torch.Tensor) -> torch.Tensor:
        """Down blocks + up-sampling + concatenation: the head's input (B, Σ up, rows, cols)."""
        x = canvas
        ups = []
        for block, up in zip(self.blocks, self.ups):
            x = block(x)
            ups.append(up(x))
        return torch.cat(ups, dim=1)

    def head(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """1×1 anchor head: score, box-code and direction maps."""
        return self.cls(feat), self.box(feat), self.dir(feat)

    def forward(self, canvas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.head(self.backbone(canvas))


class PointPillars(nn.Module):
    """Pillar feature net + scatter + :class:`DenseNet`."""

    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = config
        self.pfn_linear = nn.Linear(NUM_POINT_FEATURES, config.pfn_channels, bias=False)
        self.pfn_bn = nn.BatchNorm1d(config.pfn_channels)
        self.dense = DenseNet(config)

    def pillar_net(self, features: torch.Tensor) -> torch.Tensor:
        """Per-point pillar features ``ReLU(BN(Linear(f)))`` (Q, C) of the point features (Q, 9)."""
        return F.relu(self.pfn_bn(self.pfn_linear(features)))

    def scatter_pillars(
        self, h: torch.Tensor, point_pillar: torch.Tensor, pillar_cell: torch.Tensor, batch_size: int
    ) -> torch.Tensor:
        """Pseudo-image (B, C, ny, nx): the max of the point features ``h`` (Q, C) over each pillar
        (point→pillar index (Q,)), written at the flat cell ``b·ny·nx + row·nx + col`` of each
        pillar (P,); one ``scatter_reduce`` straight into the canvas (ReLU outputs are ≥ 0, so the
        zero canvas is neutral for the max). Equal to :meth:`scatter_pillars_reference`."""
        ny, nx = self.config.pillars.grid_shape
        C = h.shape[1]
        # Rows are (b, row, col) cells: the NCHW view of this buffer is in channels-last memory
        # format (no transposing copy); the convolutions run channels-last.
        canvas = torch.zeros(batch_size * ny * nx, C, dtype=h.dtype).scatter_reduce_(
            0, pillar_cell[point_pillar][:, None].expand(-1, C), h, "amax", include_self=True
        )
        return canvas.view(batch_size, ny, nx, C).permute(0, 3, 1, 2)

    def scatter_pillars_reference(
        self, h: torch.Tensor, point_pillar: torch.Tensor, pillar_cell: torch.Tensor, batch_size: int
    ) -> torch.Tensor:
        """Reference of :meth:`scatter_pillars`: per-pillar max into a (P, C) buffer, then copied to its cells."""
        ny, nx = self.config.pillars.grid_shape
        C = h.shape[1]
        pillar_feat = torch.zeros(len(pillar_cell), C, dtype=h.dtype).scatter_reduce(
            0, point_pillar[:, None].expand(-1, C), h, "amax", include_self=True
        )
        canvas = torch.zeros(batch_size * ny * nx, C, dtype=h.dtype).index_copy(0, pillar_cell, pillar_feat)
        return canvas.view(batch_size, ny, nx, C).permute(0, 3, 1, 2)

    def scatter(
        self, features: torch.Tensor, point_pillar: torch.Tensor, pillar_cell: torch.Tensor, batch_size: int
    ) -> torch.Tensor:
        """Pseudo-image (B, C, ny, nx) from point features (Q, 9), point→pillar index (Q,) and
        the flat cell ``b·ny·nx + row·nx + col`` of each pillar (P,)."""
        return self.scatter_pillars(self.pillar_net(features), point_pillar, pillar_cell, batch_size)

    def anchor_outputs(self, cls: torch.Tensor, box: torch.Tensor, dr: torch.Tensor) -> tuple:
        """Head maps reordered to anchor order: ``(cls (B, A), box (B, A, 7), dir (B, A, 2))``."""
        B = cls.shape[0]
        k = self.config.num_anchor_yaws
        rows, cols = cls.shape[2:]
        cls = cls.permute(0, 2, 3, 1).reshape(B, rows * cols * k)
        box = box.view(B, k, 7, rows, cols).permute(0, 3, 4, 1, 2).reshape(B, -1, 7)
        dr = dr.view(B, k, 2, rows, cols).permute(0, 3, 4, 1, 2).reshape(B, -1, 2)
        return cls, box, dr

    def forward(self, features, point_pillar, pillar_cell, batch_size: int):
        """Head outputs ``(cls (B, A), box (B, A, 7), dir (B, A, 2))`` in anchor order."""
        return self.anchor_outputs(*self.dense(self.scatter(features, point_pillar, pillar_cell, batch_size)))


def collate_pillars(frames: Sequence[Pillars], config: DetectorConfig) -> tuple:
    """Concatenate voxelised frames into the tensors of :meth:`PointPillars.forward`."""
    ny, nx = config.pillars.grid_shape
    feats, pp, cells = [], [], []
    offset = 0
    for b, p in enumerate(frames):
        feats.append(p.features)
        pp.append(p.point_pillar + offset)
        cells.append(b * ny * nx + p.coords[:, 0] * nx + p.coords[:, 1])
        offset += len(p.coords)
    return (
        torch.from_numpy(np.concatenate(feats)),
        torch.from_numpy(np.concatenate(pp)),
        torch.from_numpy(np.concatenate(cells)),
        len(frames),
    )


@dataclasses.dataclass(frozen=True)
class Targets:
    """Per-anchor training targets of one frame: labels (A,) int8 (1 pos, 0 neg, -1 ignore),
    codes (A, 7) float32, direction (A,) int64."""

    labels: np.ndarray
    codes: np.ndarray
    direction: np.ndarray


def assign_targets(anchors: np.ndarray, gt: np.ndarray, gt_points: np.ndarray) -> Targets:
    """Anchor targets (module docstring) for ground-truth boxes (M, 7) with LIDAR point counts (M,)."""
    A = len(anchors)
    labels = np.zeros(A, np.int8)
    codes = np.zeros((A, 7), np.float32)
    direction = np.zeros(A, np.int64)
    if len(gt) == 0:
        return Targets(labels, codes, direction)
    # Only anchors near some box can overlap it: cheap pre-selection by centre distance.
    near = np.min(np.hypot(anchors[:, None, 0] - gt[None, :, 0], anchors[:, None, 1] - gt[None, :, 1]), axis=1) < 6.0
    idx = np.flatnonzero(near)
    iou = bx.standup_iou(anchors[idx], gt)  # (A', M)
    seen = gt_points > 0
    best_gt = np.argmax(np.where(seen[None], iou, -1.0), axis=1)
    best_iou = iou[np.arange(len(idx)), best_gt]
    any_iou_unseen = np.max(np.where(~seen[None], iou, 0.0), axis=1) if np.any(~seen) else np.zeros(len(idx))
    lab = np.where(best_iou >= POS_IOU, 1, np.where(best_iou < NEG_IOU, 0, -1)).astype(np.int8)
    lab[(lab == 0) & (any_iou_unseen >= NEG_IOU)] = -1
    for m in np.flatnonzero(seen):  # best anchor of every seen box
        j = int(np.argmax(iou[:, m]))
        if iou[j, m] > 0:
            lab[j] = 1
            best_gt[j] = m
    labels[idx] = lab
    pos = idx[lab == 1]
    g = gt[best_gt[lab == 1]]
    codes[pos] = bx.encode_boxes(g, anchors[pos]).astype(np.float32)
    direction[pos] = bx.direction_label(g[:, 6], DIR_OFFSET)
    return Targets(labels, codes, direction)


def sigmoid_focal_loss(
    logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> torch.Tensor:
    """Element-wise focal loss (Lin et al., 2017) of sigmoid logits against 0/1 targets."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    a_t = alpha * target + (1 - alpha) * (1 - target)
    return a_t * (1 - p_t) ** gamma * ce


def detection_loss(outputs, targets: Sequence[Targets]) -> tuple[torch.Tensor, dict]:
    """Total loss and its parts (module docstring) for a batch."""
    cls, box, dr = outputs
    labels = torch.from_numpy(np.stack([t.labels for t in targets]).astype(np.int64))
    codes = torch.from_numpy(np.stack([t.codes for t in targets]))
    direction = torch.from_numpy(np.stack([t.direction for t in targets]))
    pos = labels == 1
    care = labels >= 0
    n_pos = pos.sum().clamp(min=1).float()
    cls_loss = (sigmoid_focal_loss(cls, pos.float()) * care).sum() / n_pos
    pb, pt = box[pos], codes[pos]
    angle = torch.sin(pb[:, 6] - pt[:, 6])
    diff = torch.cat([pb[:, :6] - pt[:, :6], angle[:, None]], dim=1)
    reg_loss = F.smooth_l1_loss(diff, torch.zeros_like(diff), beta=1.0 / 9.0, reduction="sum") / n_pos
    dir_loss = F.cross_entropy(dr[pos], direction[pos], reduction="sum") / n_pos
    total = cls_loss + 2.0 * reg_loss + 0.2 * dir_loss
    return total, {"cls": float(cls_loss.detach()), "reg": float(reg_loss.detach()), "dir": float(dir_loss.detach())}


def decode_candidates(outputs, anchors: np.ndarray, config: DetectorConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame the NMS candidates ``(boxes (N, 7), scores (N,))``: sigmoid score above
    ``score_threshold``, the ``pre_nms`` best, boxes decoded and their yaw resolved by the direction bin."""
    cls, box, dr = outputs
    scores = torch.sigmoid(cls).detach().numpy()
    box = box.detach().numpy()
    dr = dr.detach().numpy()
    out = []
    for b in range(len(scores)):
        s = scores[b]
        cand = np.flatnonzero(s > config.score_threshold)
        if len(cand) > config.pre_nms:
            cand = cand[np.argsort(-s[cand], kind="stable")[: config.pre_nms]]
        boxes = bx.decode_boxes(box[b, cand].astype(np.float64), anchors[cand])
        boxes[:, 6] = bx.wrap_angle(bx.apply_direction(boxes[:, 6], np.argmax(dr[b, cand], axis=1), DIR_OFFSET))
        out.append((boxes, s[cand].astype(np.float64)))
    return out


def suppress(
    boxes: np.ndarray, scores: np.ndarray, config: DetectorConfig, reference: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Rotated-BEV NMS of one frame's candidates, at most ``max_detections`` kept (best first);
    ``reference`` runs :func:`cavshield.perception.boxes.nms_bev_reference`."""
    nms = bx.nms_bev_reference if reference else bx.nms_bev
    keep = nms(boxes, scores, config.nms_iou)[: config.max_detections]
    return boxes[keep], scores[keep]


def decode_detections(outputs, anchors: np.ndarray, config: DetectorConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame ``(boxes (D, 7), scores (D,))`` after thresholding, top-k and rotated-BEV NMS."""
    return [suppress(b, s, config) for b, s in decode_candidates(outputs, anchors, config)]


@torch.no_grad()
def fold_bn(layer: nn.Module, bn: nn.Module) -> nn.Module:
    """A copy of ``layer`` (Linear, Conv2d or ConvTranspose2d) with the eval-mode BatchNorm ``bn`` folded in:
    ``W' = W · γ/σ`` per output channel, ``b' = β − γ μ / σ`` (+ ``b γ/σ``), ``σ = sqrt(var + eps)``."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    shift = bn.bias - bn.running_mean * scale
    out = copy.deepcopy(layer)
    if isinstance(layer, nn.ConvTranspose2d):
        out.weight.mul_(scale.view(1, -1, 1, 1))
    else:
        out.weight.mul_(scale.view(-1, *([1] * (layer.weight.dim() - 1))))
    bias = shift if layer.bias is None else layer.bias * scale + shift
    out.bias = nn.Parameter(bias.clone())
    return out


def fuse_for_inference(model: PointPillars) -> PointPillars:
    """An eval-only copy with every BatchNorm folded into the preceding layer (same outputs up to
    rounding); applied alike to unpruned and pruned models before timing or detection."""
    model = copy.deepcopy(model).eval()
    model.pfn_linear = fold_bn(model.pfn_linear, model.pfn_bn)
    model.pfn_bn = nn.Identity()
    for seq in list(model.dense.blocks) + list(model.dense.ups):
        mods = list(seq)
        for i in range(len(mods) - 1):
            if isinstance(mods[i + 1], nn.BatchNorm2d):
                seq[i] = fold_bn(mods[i], mods[i + 1])
                seq[i + 1] = nn.Identity()
    return model


class Detector:
    """A :class:`PointPillars` network with its anchors: point clouds in, boxes out.

    :meth:`detect` runs a BatchNorm-folded copy of the network (:func:`fuse_for_inference`), rebuilt
    whenever the parameters change identity (after training or pruning, call :meth:`refresh`).
    """

    def __init__(self, config: DetectorConfig, model: PointPillars | None = None):
        self.config = config
        self.model = model if model is not None else PointPillars(config)
        self.anchors = make_anchors(config)
        self._inference = None

    def refresh(self) -> None:
        """Drop the cached inference copy (call after changing the weights in place)."""
        self._inference = None

    @property
    def inference_model(self) -> PointPillars:
        """The BatchNorm-folded eval copy used by :meth:`detect`."""
        if self._inference is None:
            self._inference = fuse_for_inference(self.model)
        return self._inference

    @torch.no_grad()
    def detect(self, clouds: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Detected boxes and scores for each point cloud (P, 4)."""
        frames = [voxelize(c, self.config.pillars) for c in clouds]
        net = self.inference_model
        return decode_detections(net(*collate_pillars(frames, self.config)), self.anchors, self.config)
