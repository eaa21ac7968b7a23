"""Pillar detector: anchors, target assignment, a tiny model that learns, checkpoints."""

import numpy as np
import pytest
import torch

from cavshield.perception.data import generate_frames
from cavshield.perception.detector import assign_targets, make_anchors
from cavshield.perception.evaluation import evaluate_detector
from cavshield.perception.train import TrainConfig, load_detector, save_detector, train_detector
from tests.perception._tiny import TINY_DETECTOR, TINY_LIDAR


def test_anchor_grid_shape_and_positions():
    """Anchors: rows·cols·2 of them, centred on the stride-2 cells."""
    a = make_anchors(TINY_DETECTOR)
    rows, cols = TINY_DETECTOR.feature_shape
    assert a.shape == (rows * cols * 2, 7)
    assert a[0, 0] == pytest.approx(0.32) and a[0, 1] == pytest.approx(-5.12 + 0.32)  # cell 0.64 m, centre +0.32


def test_every_seen_box_gets_a_positive_anchor():
    """Each ground-truth box with LIDAR points has at least one positive anchor whose code decodes to it."""
    from cavshield.perception.boxes import decode_boxes

    anchors = make_anchors(TINY_DETECTOR)
    gt = np.array([[8.0, 1.0, 0.75, 4.6, 1.9, 1.5, 0.02], [15.0, -3.0, 0.75, 5.0, 2.0, 1.5, -0.03]])
    t = assign_targets(anchors, gt, np.array([30, 12]))
    pos = np.flatnonzero(t.labels == 1)
    assert len(pos) >= 2
    dec = decode_boxes(t.codes[pos].astype(float), anchors[pos])
    assert all(np.min(np.abs(dec[:, 0] - g[0])) < 1e-4 for g in gt)
    unseen = assign_targets(anchors, gt, np.array([30, 0]))
    near_unseen = (np.abs(anchors[:, 0] - 15) < 2) & (np.abs(anchors[:, 1] + 3) < 2)
    assert not np.any((unseen.labels == 1) & near_unseen)  # a box without points: no positives
    assert np.any((unseen.labels == -1) & near_unseen)  # ... and its anchors are ignored, not negatives


def test_tiny_detector_learns(tmp_path):
    """Training a tiny detector for a few epochs lowers the loss, detects something, and round-trips via a checkpoint."""
    frames = generate_frames(8, 3, camera=None, lidar=TINY_LIDAR)
    det, hist = train_detector(frames, TINY_DETECTOR, TrainConfig(epochs=6, batch_size=4, lr=5e-3))
    assert hist[-1] < 0.6 * hist[0]
    path = tmp_path / "det.pt"
    save_detector(path, det)
    again = load_detector(path)
    clouds = [f.cloud for f in frames[:2]]
    a, b = det.detect(clouds), again.detect(clouds)
    assert all(np.allclose(x[0], y[0]) for x, y in zip(a, b))
    r = evaluate_detector(det, frames[:4])
    assert set(r["ap"]) == {"bev", "3d"}


def test_checkpoint_errors_are_clear(tmp_path):
    """A missing file, a non-checkpoint and a checkpoint of another kind raise ValueError."""
    with pytest.raises(ValueError, match="does not exist"):
        load_detector(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a cavshield"):
        load_detector(bad)
    from cavshield.perception.lanes import LaneDetector
    from cavshield.perception.train import save_lanes
    from tests.perception._tiny import TINY_LANES

    other = tmp_path / "lanes.pt"
    save_lanes(other, LaneDetector(TINY_LANES))
    with pytest.raises(ValueError, match="expected 'detector'"):
        load_detector(other)


def test_batchnorm_folding_preserves_outputs():
    """The BatchNorm-folded inference copy gives the training network's eval outputs (up to rounding)."""
    from cavshield.perception.detector import PointPillars, collate_pillars, fuse_for_inference
    from cavshield.perception.voxel import voxelize

    torch.manual_seed(1)
    m = PointPillars(TINY_DETECTOR)
    for mod in m.modules():
        if isinstance(mod, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            mod.running_mean.uniform_(-0.2, 0.2)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.2, 0.2)
    m.eval()
    frames = generate_frames(2, 8, camera=None, lidar=TINY_LIDAR)
    inputs = collate_pillars([voxelize(f.cloud, TINY_DETECTOR.pillars) for f in frames], TINY_DETECTOR)
    fused = fuse_for_inference(m)
    assert not any(isinstance(x, torch.nn.BatchNorm2d) for x in fused.modules())
    with torch.no_grad():
        for a, b in zip(m(*inputs), fused(*inputs)):
            assert torch.allclose(a, b, atol=1e-4)


def test_fast_scatter_equals_the_reference():
    """The one-pass scatter into the canvas equals the reference (per-pillar max, then copy) bit for bit."""
    from cavshield.perception.detector import PointPillars, collate_pillars
    from cavshield.perception.voxel import voxelize

    torch.manual_seed(2)
    m = PointPillars(TINY_DETECTOR).eval()
    frames = generate_frames(3, 9, camera=None, lidar=TINY_LIDAR)
    feats, pp, cells, batch = collate_pillars([voxelize(f.cloud, TINY_DETECTOR.pillars) for f in frames], TINY_DETECTOR)
    with torch.no_grad():
        h = m.pillar_net(feats)
        fast = m.scatter_pillars(h, pp, cells, batch)
        ref = m.scatter_pillars_reference(h, pp, cells, batch)
    assert fast.shape == ref.shape and torch.equal(fast, ref)
    assert int((ref.abs().sum(dim=1) > 0).sum()) <= len(cells)  # only pillar cells are non-zero
