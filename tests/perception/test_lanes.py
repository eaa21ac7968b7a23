"""Lane net: targets from the pinhole model and a tiny model that learns."""

import numpy as np

from cavshield.perception.data import generate_frames
from cavshield.perception.evaluation import evaluate_lanes
from cavshield.perception.lanes import boundary_columns, lane_targets
from cavshield.perception.scene import SceneSampler
from cavshield.perception.train import TrainConfig, train_lanes
from tests.perception._tiny import TINY_LANES


def test_row_anchors_scale_the_paper_rows():
    """28 anchors 100…370 step 10 on 375 rows, scaled by H/375."""
    r = TINY_LANES.row_anchors
    assert len(r) == 28 and r[0] == 100 * 48 / 375 and r[-1] == 370 * 48 / 375


def test_targets_match_projection_of_the_boundary():
    """The target cell of each present boundary contains the pinhole projection of the boundary point."""
    scene = SceneSampler().sample(np.random.default_rng(4))
    labels, seg = lane_targets(scene, TINY_LANES)
    cols, exist = boundary_columns(scene, TINY_LANES.camera, TINY_LANES.row_anchors, TINY_LANES.lane_range)
    cam = TINY_LANES.camera
    for r, v in enumerate(TINY_LANES.row_anchors):
        x = cam.ground_distance_of_row(v)
        for j in range(4):
            if exist[r, j]:
                u = cam.project(np.array([x, scene.boundary_y(np.array(x))[j], 0.0]))[0]
                assert labels[r, j] == int(u // TINY_LANES.cell_width)
            else:
                assert labels[r, j] == TINY_LANES.griding_num
    assert exist[:, 1:3].any() and set(np.unique(seg)) <= set(range(5))


def test_tiny_lane_net_learns():
    """A tiny lane net's loss falls and its column error beats a uniform-random guess (chance ≈ W/3)."""
    frames = generate_frames(48, 7, camera=TINY_LANES.camera, lidar=None)
    lanes, hist = train_lanes(frames, TINY_LANES, TrainConfig(epochs=8, batch_size=8, lr=5e-3))
    assert hist[-1] < 0.7 * hist[0]
    r = evaluate_lanes(lanes, frames[:16])
    gt = [
        boundary_columns(f.scene, TINY_LANES.camera, TINY_LANES.row_anchors, TINY_LANES.lane_range) for f in frames[:16]
    ]
    gt_cols, gt_exist = np.stack([g[0] for g in gt]), np.stack([g[1] for g in gt])
    err = np.abs(r["cols"] - gt_cols)[gt_exist].mean()
    assert err < TINY_LANES.camera.width_px / 3 * 0.5
    assert r["accuracy"] > 0.05
