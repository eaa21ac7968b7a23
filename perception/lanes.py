"""Lane detection in the style of Ultra-Fast-Lane-Detection (Qin, Wang & Li, ECCV 2020).

The image is cut into ``griding_num`` (paper 100) equal columns; at each **row anchor** (paper: rows
100, 110, …, 370 of the original 375-row image, scaled to the image height) the net classifies, for
each of the ``n_lanes + 1`` lane boundaries (boundary 0 = left road edge, as in
:class:`cavshield.perception.scene.Scene`), which column the boundary crosses, or "no lane" (class
``griding_num``). Ground truth comes from the flat-ground pinhole model: row ``v`` sees the ground at
``x = f_y h / (v − c_y)``; the boundary's column is ``u = c_x − f_x y(x) / x``; a boundary beyond
``lane_range`` or outside the image is "no lane".

Network: a small ResNet (basic residual blocks, He et al. 2016; written here since torchvision is not
available) to stride 16, a 1×1 conv to 8 channels, and a two-layer MLP to ``(griding_num + 1) ×
rows × lanes`` logits (UFLD's "global" classification head). During training an **auxiliary
segmentation** branch predicts per-pixel boundary labels (0 background, j + 1 boundary j) at stride
4 from the concatenated multi-scale features (UFLD's auxiliary branch, dropped at inference).
Loss: cross entropy of the row-anchor classification + ``aux_weight`` × segmentation cross entropy.
Decoding (UFLD): the column is the expectation of the cell index under the softmax over the grid
cells; the boundary is present when the arg-max class is not "no lane".
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cavshield.perception.scene import Scene
from cavshield.perception.sensors import CameraConfig

#: Row anchors of the paper on the original 375-row image. [px]
PAPER_ROW_ANCHORS = tuple(range(100, 371, 10))


@dataclasses.dataclass(frozen=True)
class LaneConfig:
    """Lane net geometry and architecture."""

    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    """The camera whose images the net reads."""
    n_lanes: int = 3
    """Lanes of the road; the net detects ``n_lanes + 1`` boundaries."""
    griding_num: int = 100
    """Number of column cells (paper 100)."""
    row_anchors_orig: tuple = PAPER_ROW_ANCHORS
    """Row anchors on the original 375-row image. [px]"""
    lane_range: float = 70.0
    """Boundaries farther than this are not annotated (TuSimple-like annotation range). [m]"""
    channels: tuple = (16, 32, 64, 128)
    """Widths of the stem and the three residual stages (each stride 2)."""
    hidden: int = 256
    """Width of the classification MLP."""
    mid_channels: tuple = ()
    """Widths of the first conv of the three residual blocks (``()``: the block's output width;
    channel pruning makes them smaller)."""
    aux_weight: float = 1.0
    """Weight of the auxiliary segmentation loss."""

    def __post_init__(self) -> None:
        if isinstance(self.camera, dict):
            object.__setattr__(self, "camera", CameraConfig(**self.camera))
        object.__setattr__(self, "row_anchors_orig", tuple(int(r) for r in self.row_anchors_orig))
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        object.__setattr__(self, "mid_channels", tuple(int(c) for c in self.mid_channels))
        if self.n_lanes < 1 or self.griding_num < 2:
            raise ValueError("LaneConfig.n_lanes must be >= 1 and griding_num >= 2")
        if len(self.channels) != 4 or min(self.channels) < 1:
            raise ValueError("LaneConfig.channels must be 4 positive widths")
        if self.mid_channels and (len(self.mid_channels) != 3 or min(self.mid_channels) < 1):
            raise ValueError("LaneConfig.mid_channels must be empty or 3 positive widths")
        if self.camera.height_px % 16 or self.camera.width_px % 16:
            raise ValueError("LaneConfig: camera height_px and width_px must be multiples of 16")
        if not self.row_anchors_orig or min(self.row_anchors_orig) < 0:
            raise ValueError("LaneConfig.row_anchors_orig must be non-empty and >= 0")
        if self.lane_range <= 0 or self.hidden < 1 or self.aux_weight < 0:
            raise ValueError("LaneConfig.lane_range and hidden must be > 0, aux_weight >= 0")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def num_boundaries(self) -> int:
        return self.n_lanes + 1

    @property
    def block_mid_channels(self) -> tuple:
        """Width of the first conv of each residual block."""
        return self.mid_channels or tuple(self.channels[1:])

    @property
    def row_anchors(self) -> np.ndarray:
        """Row anchors (R,) on the resized image (pixel-row coordinate of the row's centre). [px]"""
        return np.asarray(self.row_anchors_orig, float) * self.camera.height_px / CameraConfig.ORIG_HEIGHT

    @property
    def cell_width(self) -> float:
        """Width of one column cell. [px]"""
        return self.camera.width_px / self.griding_num


def boundary_columns(
    scene: Scene, camera: CameraConfig, rows: np.ndarray, lane_range: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth column (R, L) [px] and existence (R, L) of every boundary at image rows ``rows``."""
    x = camera.ground_distance_of_row(rows)  # (R,)
    finite = np.isfinite(x) & (x <= lane_range)
    xs = np.where(finite, x, 1.0)
    y = scene.boundary_y(xs).T  # (R, L)
    u = camera.cx - camera.fx * y / xs[:, None]
    exist = finite[:, None] & (u >= 0) & (u < camera.width_px)
    return np.where(exist, u, -1.0), exist


def lane_targets(scene: Scene, config: LaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Row-anchor class labels (R, L) int64 in ``[0, griding_num]`` and the stride-4 segmentation
    labels (H/4, W/4) int64 (0 background, j + 1 boundary j, drawn ±1 cell wide)."""
    cam = config.camera
    cols, exist = boundary_columns(scene, cam, config.row_anchors, config.lane_range)
    labels = np.where(exist, np.floor(cols / config.cell_width), config.griding_num).astype(np.int64)
    labels = np.clip(labels, 0, config.griding_num)
    hs, ws = cam.height_px // 4, cam.width_px // 4
    seg_rows = (np.arange(hs) + 0.5) * 4
    scols, sexist = boundary_columns(scene, cam, seg_rows, config.lane_range)
    seg = np.zeros((hs, ws), np.int64)
    grid = (np.arange(ws) + 0.5) * 4
    for j in range(config.num_boundaries):
        near = sexist[:, j, None] & (np.abs(grid[None, :] - scols[:, j, None]) <= 4.0)
        seg[near] = j + 1
    return labels, seg


class BasicBlock(nn.Module):
    """ResNet basic block: two 3×3 convs with BN (``cin → cmid → cout``), identity (or 1×1-projected) shortcut."""

    def __init__(self, cin: int, cout: int, stride: int, cmid: int | None = None):
        super().__init__()
        cmid = cout if cmid is None else cmid
        self.conv1 = nn.Conv2d(cin, cmid, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cmid)
        self.conv2 = nn.Conv2d(cmid, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.short is None else self.short(x)))


class LaneNet(nn.Module):
    """UFLD-style row-anchor classifier with an auxiliary segmentation branch (module docstring)."""

    def __init__(self, config: LaneConfig):
        super().__init__()
        self.config = config
        c0, c1, c2, c3 = config.channels
        m1, m2, m3 = config.block_mid_channels
        self.stem = nn.Sequential(nn.Conv2d(3, c0, 3, 2, 1, bias=False), nn.BatchNorm2d(c0), nn.ReLU())
        self.layer1 = BasicBlock(c0, c1, 2, m1)  # stride 4
        self.layer2 = BasicBlock(c1, c2, 2, m2)  # stride 8
        self.layer3 = BasicBlock(c2, c3, 2, m3)  # stride 16
        H, W = config.camera.height_px, config.camera.width_px
        self.pool = nn.Conv2d(c3, 8, 1)
        n_out = (config.griding_num + 1) * len(config.row_anchors_orig) * config.num_boundaries
        self.cls = nn.Sequential(
            nn.Linear(8 * (H // 16) * (W // 16), config.hidden), nn.ReLU(), nn.Linear(config.hidden, n_out)
        )
        self.aux = nn.Sequential(
            nn.Conv2d(c1 + c2 + c3, 32, 1, bias=False),
            nn.BatchNorm2d(32),
            nn.ReLU(),
            nn.Conv2d(32, config.num_boundaries + 1, 1),
        )

    def forward(self, image: torch.Tensor, with_aux: bool = False):
        """Logits (B, G+1, R, L) [and segmentation logits (B, L+1, H/4, W/4) when ``with_aux``]."""
        x1 = self.layer1(self.stem(image))
        x2 = self.layer2(x1)
        x3 = self.layer3(x2)
        B = image.shape[0]
        cfg = self.config
        logits = self.cls(self.pool(x3).flatten(1)).view(
            B, cfg.griding_num + 1, len(cfg.row_anchors_orig), cfg.num_boundaries
        )
        if not with_aux:
            return logits
        size = x1.shape[2:]
        feat = torch.cat(
            [
                x1,
                F.interpolate(x2, size=size, mode="bilinear", align_corners=False),
                F.interpolate(x3, size=size, mode="bilinear", align_corners=False),
            ],
            dim=1,
        )
        return logits, self.aux(feat)


def lane_loss(model: LaneNet, images: torch.Tensor, labels: torch.Tensor, seg: torch.Tensor) -> torch.Tensor:
    """Classification cross entropy + ``aux_weight`` × auxiliary segmentation cross entropy."""
    logits, seg_logits = model(images, with_aux=True)
    loss = F.cross_entropy(logits, labels)
    if model.config.aux_weight > 0:
        loss = loss + model.config.aux_weight * F.cross_entropy(seg_logits, seg)
    return loss


def decode_lanes_reference(logits: torch.Tensor, config: LaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Columns (B, R, L) [px] and existence (B, R, L) from logits (UFLD expectation decoding).

    ``col = cell_width · (Σ_g g · softmax_g(logits[:G]) + 0.5)``; present when ``argmax_c logits ≠ G``.
    """
    G = config.griding_num
    prob = torch.softmax(logits[:, :G], dim=1)
    idx = torch.arange(G, dtype=prob.dtype).view(1, G, 1, 1)
    loc = (prob * idx).sum(dim=1) + 0.5  # cell units, centre of the cell
    exist = logits.argmax(dim=1) != G
    return (loc * config.cell_width).numpy(), exist.numpy()


def decode_lanes(logits: torch.Tensor, config: LaneConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`decode_lanes_reference` as one (G+1, B·R·L) matrix: the softmax expectation is a
    matrix-vector product of the exponentials with the cell indices, ``argmax ≠ G`` is
    ``max over the cells < the "no lane" logit`` (ties go to the first index, the cells, as in arg-max)."""
    G = config.griding_num
    B, _, R, L = logits.shape
    z = logits.detach().numpy().reshape(B, G + 1, R * L).transpose(1, 0, 2).reshape(G + 1, B * R * L)
    cells = z[:G]
    top = cells.max(axis=0)
    e = np.exp(cells - top)
    loc = (_cell_index(G) @ e) / e.sum(axis=0) + 0.5
    exist = top >= z[G]
    return (loc * config.cell_width).reshape(B, R, L), exist.reshape(B, R, L)


def _cell_index(G: int) -> np.ndarray:
    return np.arange(G, dtype=np.float32)


@torch.no_grad()
def fuse_lanes_for_inference(model: LaneNet) -> LaneNet:
    """An eval-only copy with every BatchNorm folded into its conv (same logits up to rounding) and
    the training-only auxiliary branch dropped."""
    from cavshield.perception.detector import fold_bn

    model = copy.deepcopy(model).eval()
    model.stem[0] = fold_bn(model.stem[0], model.stem[1])
    model.stem[1] = nn.Identity()
    for block in (model.layer1, model.layer2, model.layer3):
        block.conv1, block.bn1 = fold_bn(block.conv1, block.bn1), nn.Identity()
        block.conv2, block.bn2 = fold_bn(block.conv2, block.bn2), nn.Identity()
        if block.short is not None:
            block.short[0], block.short[1] = fold_bn(block.short[0], block.short[1]), nn.Identity()
    model.aux = None
    return model


class LaneDetector:
    """A trained :class:`LaneNet`: images in, boundary points out.

    :meth:`detect` runs a BatchNorm-folded copy (:func:`fuse_lanes_for_inference`) and the matrix
    decoding :func:`decode_lanes`; ``reference=True`` runs the training module and
    :func:`decode_lanes_reference`. After changing the weights in place call :meth:`refresh`.
    """

    def __init__(self, config: LaneConfig, model: LaneNet | None = None):
        self.config = config
        self.model = model if model is not None else LaneNet(config)
        self._inference = None
        cam = config.camera
        x = cam.ground_distance_of_row(config.row_anchors)  # (R,)
        self._row_x = np.where(np.isfinite(x), x, 0.0)[:, None]  # [m]
        self._row_finite = np.isfinite(x)[:, None]

    def refresh(self) -> None:
        """Drop the cached inference copy (call after changing the weights in place)."""
        self._inference = None

    @property
    def inference_model(self) -> LaneNet:
        """The BatchNorm-folded eval copy used by :meth:`detect`."""
        if self._inference is None:
            self._inference = fuse_lanes_for_inference(self.model)
        return self._inference

    @torch.no_grad()
    def detect(self, images: np.ndarray, reference: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Columns (B, R, L) [px] and existence (B, R, L) for images (B, 3, H, W) in [0, 1]."""
        x = torch.from_numpy(np.ascontiguousarray(images, dtype=np.float32))
        if reference:
            self.model.eval()
            return decode_lanes_reference(self.model(x), self.config)
        return decode_lanes(self.inference_model(x), self.config)

    def ground_points(self, cols: np.ndarray, exist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat-ground ego-frame points (R, L, 2) ``x, y`` [m] of one image's boundary points and their validity."""
        xs = self._row_x
        y = (self.config.camera.cx - cols) * xs / self.config.camera.fx
        return np.stack([np.broadcast_to(xs, y.shape), y], axis=-1), exist & self._row_finite
