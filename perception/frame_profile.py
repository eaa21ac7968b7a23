"""Per-stage latency profile of one shared-vision frame, unpruned vs pruned, reference vs fast paths.

A frame runs, in order and on one thread, the stages

==========================  =================================================================
voxelisation                :func:`~cavshield.perception.voxel.voxelize` + collation to tensors
pillar feature net          ``ReLU(Linear(f))`` on every point (BatchNorm folded)
scatter                     max over each pillar's points, written into the pseudo-image
backbone                    down blocks + up-sampling + concatenation
head                        1×1 anchor convs + reordering to anchor order
decoding                    sigmoid, threshold, top ``pre_nms``, box decoding, direction bins
NMS                         rotated-BEV greedy NMS
lane net                    the lane network's forward pass (reference: the training module;
                            fast: its BatchNorm-folded copy)
lane post-processing        UFLD expectation decoding + lifting the points to the ground
fusion                      boundary fits, lane index and the shared-vision features
==========================  =================================================================

``network`` = pillar feature net + scatter + backbone + head; ``detector end to end`` = voxelisation
+ network + decoding + NMS; ``frame`` = all stages (the shared-vision step: lane net + detector +
fusion). The lane net may differ per variant (``lanes`` a dict by detector name: the unpruned
detector with the unpruned lane net, the pruned one with the pruned lane net). Each variant
(unpruned / pruned × reference / fast paths) times every stage with
``time.perf_counter`` inside one call per frame; the variants run interleaved round-robin over the
frames, ``repeats`` times, and every row is the median over those calls (derived rows: the median of
the per-call sums). Ratios (unpruned / pruned, reference / fast) come from the same run.

Latency does not depend on the weights except through the number of boxes reaching NMS and fusion.
With freshly initialised models (``planted=True``) almost no anchor passes the score threshold, so
the NMS stage instead gets :func:`planted_candidates` — what a trained detector fires on: every
anchor whose bounding-rectangle IoU with a visible ground-truth vehicle is ≥ ``PLANTED_IOU``, as a
box jittered about that vehicle, at most ``pre_nms`` (the detector's cap) — and fusion gets the true
lane-mark points (what a perfect lane net gives). With trained models every stage uses the models'
own outputs.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from cavshield.perception import boxes as bx
from cavshield.perception.data import Frame
from cavshield.perception.detector import Detector, DetectorConfig, collate_pillars, decode_candidates, suppress
from cavshield.perception.fusion import fuse, fuse_reference
from cavshield.perception.lanes import LaneDetector, boundary_columns, decode_lanes, decode_lanes_reference
from cavshield.perception.voxel import voxelize, voxelize_reference

DETECTOR_STAGES = ("voxelisation", "pillar feature net", "scatter", "backbone", "head", "decoding", "NMS")
LANE_STAGES = ("lane net", "lane post-processing", "fusion")
STAGES = DETECTOR_STAGES + LANE_STAGES
DERIVED = {
    "network": ("pillar feature net", "scatter", "backbone", "head"),
    "detector end to end": DETECTOR_STAGES,
    "frame (shared-vision step)": STAGES,
}

#: Widths of the pruned detector of the recorded bench run (perception/README.md: 15,503 parameters),
#: used when no trained pruned checkpoint is at hand.
PRUNED_CONFIG = DetectorConfig(pfn_channels=6, block_channels=((6, 6), (13, 13), (26, 26)), up_channels=(6, 6, 6))
#: Bounding-rectangle IoU with a ground-truth vehicle above which an anchor fires in the planted
#: candidates (between the training's negative 0.45 and positive 0.6 thresholds).
PLANTED_IOU = 0.5
#: Jitter of the planted boxes about their vehicle: centre [m], yaw [rad], relative size.
PLANTED_SIGMA = (0.15, 0.03, 0.03)
#: Fewest LIDAR points for a vehicle to draw planted candidates (the metrics' don't-care limit).
PLANTED_MIN_POINTS = 5


def planted_candidates(frame: Frame, detector: Detector, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """NMS candidates ``(boxes (N, 7), scores (N,))`` of a trained detector's kind (module docstring).

    Score of a firing anchor: ``0.2 + 0.8 · IoU · u``, ``u ~ U(0.8, 1)``; the ``pre_nms`` best are kept.
    """
    cfg = detector.config
    gt = frame.scene.boxes[frame.box_points >= PLANTED_MIN_POINTS]
    if len(gt) == 0:
        return np.zeros((0, 7)), np.zeros(0)
    anchors = detector.anchors
    near = np.min(np.hypot(anchors[:, None, 0] - gt[None, :, 0], anchors[:, None, 1] - gt[None, :, 1]), axis=1) < 6.0
    idx = np.flatnonzero(near)
    iou = bx.standup_iou(anchors[idx], gt)
    best = np.argmax(iou, axis=1)
    best_iou = iou[np.arange(len(idx)), best]
    fire = best_iou >= PLANTED_IOU
    g = gt[best[fire]].copy()
    n = len(g)
    s_xy, s_yaw, s_size = PLANTED_SIGMA
    g[:, :2] += rng.normal(0.0, s_xy, (n, 2))
    g[:, 3:6] *= 1.0 + rng.normal(0.0, s_size, (n, 3))
    g[:, 6] = bx.wrap_angle(g[:, 6] + rng.normal(0.0, s_yaw, n))
    scores = cfg.score_threshold + (1.0 - cfg.score_threshold) * best_iou[fire] * rng.uniform(0.8, 1.0, n)
    top = np.argsort(-scores, kind="stable")[: cfg.pre_nms]
    return g[top], scores[top]


def true_lane_points(frame: Frame, lanes: LaneDetector) -> tuple[np.ndarray, np.ndarray]:
    """Ground points (R, L, 2) [m] and validity (R, L) of the true lane marks at the row anchors."""
    cfg = lanes.config
    cols, exist = boundary_columns(frame.scene, cfg.camera, cfg.row_anchors, cfg.lane_range)
    return lanes.ground_points(cols, exist)


@torch.no_grad()
def frame_stages(
    detector: Detector,
    lanes: LaneDetector,
    frame: Frame,
    fast: bool,
    planted: tuple | None = None,
) -> dict:
    """Seconds spent in every stage (:data:`STAGES`) on one frame.

    Args:
        fast: the fast paths (else the reference ones) of voxelisation, scatter, NMS, the lane net
            (BatchNorm folded), its decoding and the boundary fits of fusion.
        planted: ``(candidates, lane points)`` replacing the models' own NMS input and the lane
            points reaching fusion (module docstring); ``None`` uses the models' outputs.
    """
    cfg = detector.config
    net = detector.inference_model
    t = [time.perf_counter()]
    vox = (voxelize if fast else voxelize_reference)(frame.cloud, cfg.pillars)
    feats, pp, cells, batch = collate_pillars([vox], cfg)
    t.append(time.perf_counter())
    h = net.pillar_net(feats)
    t.append(time.perf_counter())
    canvas = (net.scatter_pillars if fast else net.scatter_pillars_reference)(h, pp, cells, batch)
    t.append(time.perf_counter())
    feat = net.dense.backbone(canvas)
    t.append(time.perf_counter())
    outputs = net.anchor_outputs(*net.dense.head(feat))
    t.append(time.perf_counter())
    boxes, scores = decode_candidates(outputs, detector.anchors, cfg)[0]
    t.append(time.perf_counter())
    if planted is not None:
        boxes, scores = planted[0]
    boxes, scores = suppress(boxes, scores, cfg, reference=not fast)
    t.append(time.perf_counter())
    image = torch.from_numpy(np.ascontiguousarray(frame.image[None]))
    if fast:
        logits = lanes.inference_model(image)
    else:
        lanes.model.eval()
        logits = lanes.model(image)
    t.append(time.perf_counter())
    cols, exist = (decode_lanes if fast else decode_lanes_reference)(logits, lanes.config)
    pts, ok = lanes.ground_points(cols[0], exist[0])
    t.append(time.perf_counter())
    if planted is not None:
        pts, ok = planted[1]
    (fuse if fast else fuse_reference)(boxes, scores, pts, ok)
    t.append(time.perf_counter())
    return dict(zip(STAGES, np.diff(t)))


def profile_frames(
    detectors: dict,
    lanes: LaneDetector | dict,
    frames: Sequence[Frame],
    repeats: int,
    planted: bool,
    seed: int = 0,
    warmup: int = 2,
) -> dict:
    """Median stage and derived times [s]: ``{(name, path): {row: seconds}}`` for each detector
    ``name`` of ``detectors`` and ``path`` in ``("reference", "fast")`` (module docstring)."""
    if repeats < 1 or not frames:
        raise ValueError(f"repeats must be >= 1 and frames non-empty, got {repeats}, {len(frames)}")
    rng = np.random.default_rng(seed)
    lanes_of = lanes if isinstance(lanes, dict) else {name: lanes for name in detectors}
    extra = {}
    for name, det in detectors.items():
        extra[name] = [
            (planted_candidates(f, det, rng), true_lane_points(f, lanes_of[name])) if planted else None for f in frames
        ]
    variants = [(name, path) for path in ("reference", "fast") for name in detectors]
    samples = {v: [] for v in variants}
    for r in range(warmup + repeats):
        for i, f in enumerate(frames):
            for name, path in variants:
                st = frame_stages(detectors[name], lanes_of[name], f, path == "fast", extra[name][i])
                if r >= warmup:
                    samples[(name, path)].append(st)
    return {v: summarise(rows) for v, rows in samples.items()}


def summarise(rows: Sequence[dict]) -> dict:
    """Median of each stage over the calls ``rows`` (dicts of stage seconds) and, for each derived
    row (:data:`DERIVED`), the median of the per-call sums of its stages. [s]"""
    med = {s: float(np.median([row[s] for row in rows])) for s in STAGES}
    for d, parts in DERIVED.items():
        med[d] = float(np.median([sum(row[s] for s in parts) for row in rows]))
    return med


def format_profile(result: dict, names: tuple = ("unpruned", "pruned")) -> str:
    """The profile as a table: per path the two detectors' times [ms] and their ratio, then the
    reference / fast speed-up of each detector."""
    a, b = names
    rows = list(STAGES) + list(DERIVED)
    head = (
        f"  {'stage':<28}{'reference (before)':^27}|{'fast (after)':^27}| reference/fast\n"
        f"  {'':<28}{a:>9}{b:>9}{'ratio':>9}|{a:>9}{b:>9}{'ratio':>9}|{a:>9}{b:>9}"
    )
    lines = [head]
    for row in rows:
        if row == next(iter(DERIVED)):
            lines.append("  " + "-" * 111)
        vals = [1e3 * result[(n, p)][row] for p in ("reference", "fast") for n in names]
        ratio = [vals[0] / max(vals[1], 1e-12), vals[2] / max(vals[3], 1e-12)]
        speed = [vals[0] / max(vals[2], 1e-12), vals[1] / max(vals[3], 1e-12)]
        lines.append(
            f"  {row:<28}{vals[0]:7.2f}ms{vals[1]:7.2f}ms{ratio[0]:8.2f}x|"
            f"{vals[2]:7.2f}ms{vals[3]:7.2f}ms{ratio[1]:8.2f}x|{speed[0]:8.2f}x{speed[1]:8.2f}x"
        )
    fps = [1.0 / result[(n, p)]["frame (shared-vision step)"] for p in ("reference", "fast") for n in names]
    lines.append(
        f"  {'frames/s (shared vision)':<28}{fps[0]:9.1f}{fps[1]:9.1f}{'':>9}|{fps[2]:9.1f}{fps[3]:9.1f}{'':>9}|"
    )
    return "\n".join(lines)
