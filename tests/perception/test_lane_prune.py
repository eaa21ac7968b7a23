"""Lane net: BatchNorm folding, matrix decoding and ADMM channel pruning against their references."""

import dataclasses

import numpy as np
import pytest
import torch

from cavshield.perception.data import generate_frames
from cavshield.perception.lane_prune import (
    LanePruneConfig,
    lane_channel_groups,
    lane_keep_ratios,
    lane_widths,
    prune_lanes,
    remove_lane_channels,
)
from cavshield.perception.lanes import LaneConfig, LaneDetector, LaneNet, decode_lanes, decode_lanes_reference
from cavshield.perception.prune import ADMM, PruneConfig, count_parameters, group_params, hard_prune_groups
from cavshield.perception.train import load_lanes, save_lanes
from tests.perception._tiny import TINY_CAMERA, TINY_LANES, assert_admm_reaches_the_constraint_set


def _randomised_lanes(config: LaneConfig = TINY_LANES, seed: int = 0) -> LaneNet:
    """A lane net with non-trivial BatchNorm statistics (so folding and zeroing are really exercised)."""
    torch.manual_seed(seed)
    m = LaneNet(config)
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.1, 0.1)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.2, 0.2)
    return m.eval()


def _images(n: int = 3, seed: int = 4) -> torch.Tensor:
    frames = generate_frames(n, seed, camera=TINY_CAMERA, lidar=None)
    return torch.from_numpy(np.ascontiguousarray(np.stack([f.image for f in frames])))


def test_folded_lane_net_gives_the_logits_of_the_training_module():
    """The BatchNorm-folded inference copy computes the eval-mode module's logits (to float rounding)."""
    m = _randomised_lanes()
    det = LaneDetector(TINY_LANES, m)
    x = _images()
    with torch.no_grad():
        assert torch.allclose(det.inference_model(x), m(x), atol=1e-4, rtol=1e-4)
    assert not any(isinstance(mod, torch.nn.BatchNorm2d) for mod in det.inference_model.modules())


@pytest.mark.parametrize("shape", [(1, 3, 2), (2, 5, 4)])
def test_matrix_decoding_equals_the_reference(shape):
    """decode_lanes (one matrix product) equals the torch softmax-expectation reference, ties included."""
    cfg = dataclasses.replace(TINY_LANES, griding_num=7)
    B, R, L = shape
    rng = np.random.default_rng(1)
    logits = torch.from_numpy(rng.normal(0, 3, (B, cfg.griding_num + 1, R, L)).astype(np.float32))
    logits[0, cfg.griding_num, 0, 0] = logits[0, 2, 0, 0]  # tie of a cell with "no lane" → present
    logits[0, :, 0, 1] = 1.0  # all equal → arg-max is cell 0, present
    c_ref, e_ref = decode_lanes_reference(logits, cfg)
    c, e = decode_lanes(logits, cfg)
    assert c.shape == c_ref.shape == (B, R, L) and np.array_equal(e, e_ref)
    assert np.allclose(c, c_ref, atol=1e-4)
    assert e[0, 0, 0] and e[0, 0, 1]


def test_detect_fast_equals_reference_on_images():
    """LaneDetector.detect (folded net + matrix decoding) gives the reference path's columns and existence."""
    det = LaneDetector(TINY_LANES, _randomised_lanes())
    x = _images().numpy()
    c_ref, e_ref = det.detect(x, reference=True)
    c, e = det.detect(x)
    assert np.array_equal(e, e_ref) and np.allclose(c, c_ref, atol=1e-3)


def test_ground_points_follow_the_inverse_pinhole_model():
    """x = f_y h / (v − c_y) at each row anchor, y = (c_x − u) x / f_x; rows above the horizon are invalid."""
    det = LaneDetector(TINY_LANES)
    cam = TINY_CAMERA
    R, L = len(TINY_LANES.row_anchors_orig), TINY_LANES.num_boundaries
    cols = np.random.default_rng(0).uniform(0, cam.width_px, (R, L))
    pts, ok = det.ground_points(cols, np.ones((R, L), bool))
    v = TINY_LANES.row_anchors
    x = cam.fy * cam.mount_height / (v - cam.cy)
    below = v > cam.cy
    assert np.array_equal(ok, np.repeat(below[:, None], L, axis=1))
    assert np.allclose(pts[below, :, 0], x[below, None])
    assert np.allclose(pts[below, :, 1], (cam.cx - cols[below]) * x[below, None] / cam.fx)


def test_removal_after_hard_projection_preserves_logits_and_aux():
    """Zeroing channel groups then removing them keeps the logits and the aux segmentation unchanged."""
    m = _randomised_lanes()
    x = _images()
    groups = lane_channel_groups(m)
    cfg = LanePruneConfig(conv_keep_ratio=0.5, hidden_keep_ratio=0.25)
    drops = hard_prune_groups([g for _, g in groups], lane_keep_ratios([n for n, _ in groups], cfg))
    with torch.no_grad():
        before = m(x, with_aux=True)
    n_before = count_parameters(m)
    m = remove_lane_channels(m, groups, drops)
    config = m.config
    with torch.no_grad():
        after = m(x, with_aux=True)
    # TINY_LANES: channels (8, 8, 16, 16), hidden 32 → half the channels, a quarter of the units
    assert config.channels == (4, 4, 8, 8) and config.mid_channels == (4, 8, 8) and config.hidden == 8
    assert lane_widths(m) == {"channels": [4, 4, 8, 8], "mid_channels": [4, 8, 8], "hidden": 8}
    assert count_parameters(m) < 0.5 * n_before
    for a, b in zip(before, after):
        assert a.shape == b.shape and torch.allclose(a, b, atol=1e-5)
    rebuilt = LaneNet(config)  # the config alone rebuilds the pruned architecture
    rebuilt.load_state_dict(m.state_dict())
    m.train()
    logits, seg = m(x, with_aux=True)
    (logits.sum() + seg.sum()).backward()  # the smaller net trains


def test_residual_groups_share_their_channels():
    """A block's second conv and its shortcut form one group: the projection keeps the same channels in both."""
    m = _randomised_lanes()
    names = [n for n, _ in lane_channel_groups(m)]
    assert names == ["stem", "layer1.mid", "layer1.out", "layer2.mid", "layer2.out", "layer3.mid", "layer3.out"] + [
        "hidden"
    ]
    out = dict(lane_channel_groups(m))["layer2.out"]
    rows = group_params(out)
    assert rows.shape[0] == m.layer2.conv2.out_channels
    hard_prune_groups([out], [0.5])
    kept_conv = (m.layer2.conv2.weight.flatten(1).abs().sum(1) > 0).numpy()
    kept_short = (m.layer2.short[0].weight.flatten(1).abs().sum(1) > 0).numpy()
    assert np.array_equal(kept_conv, kept_short) and kept_conv.sum() == rows.shape[0] // 2


def test_admm_on_lane_groups_reaches_the_constraint_set():
    """The proximal term over the lane groups drives ‖W − Z‖²/‖W‖² down while ρ grows."""
    m = _randomised_lanes()
    groups = [g for _, g in lane_channel_groups(m)]
    admm = ADMM(m, [0.5] * len(groups), rho=1.0, groups=groups)
    assert_admm_reaches_the_constraint_set(m, admm)


def test_prune_lanes_end_to_end(tmp_path):
    """prune_lanes shrinks every group, keeps the logits' shape and round-trips through a checkpoint."""
    frames = generate_frames(4, 6, camera=TINY_CAMERA, lidar=None)
    lanes = LaneDetector(TINY_LANES, _randomised_lanes())
    pruned, report = prune_lanes(lanes, frames, LanePruneConfig(admm_epochs=1, finetune_epochs=1, batch_size=2))
    assert report["widths_after"] == {"channels": [4, 4, 8, 8], "mid_channels": [4, 8, 8], "hidden": 8}
    assert lane_widths(lanes.model)["channels"] == [8, 8, 16, 16]  # the input is untouched
    x = _images(1)
    with torch.no_grad():
        assert lanes.model(x).shape == pruned.model(x).shape
    save_lanes(tmp_path / "p.pt", pruned)
    again = load_lanes(tmp_path / "p.pt")
    assert again.config == pruned.config
    c, e = again.detect(x.numpy())
    c_ref, e_ref = pruned.detect(x.numpy(), reference=True)
    assert np.array_equal(e, e_ref) and np.allclose(c, c_ref, atol=1e-3)


@pytest.mark.parametrize(
    "make,named",
    [
        (lambda: LanePruneConfig(conv_keep_ratio=0.0), "LanePruneConfig.conv_keep_ratio"),
        (lambda: LanePruneConfig(rho=0.0), "LanePruneConfig.rho"),
        (lambda: LanePruneConfig(updates_per_epoch=0), "LanePruneConfig epochs"),
        (lambda: LanePruneConfig(batch_size=0), "LanePruneConfig.batch_size"),
        (lambda: PruneConfig(keep_ratio=1.5), "PruneConfig.keep_ratio"),
        (lambda: PruneConfig(rho_growth=0.5), "PruneConfig.rho"),
        (lambda: PruneConfig(finetune_epochs=-1), "PruneConfig epochs"),
    ],
)
def test_prune_configurations_name_the_bad_field(make, named):
    """Both pruning configurations share one ADMM schedule; a bad value names the configuration and field."""
    with pytest.raises(ValueError, match=named):
        make()
    assert LanePruneConfig().admm_epochs == 2 and PruneConfig().admm_epochs == 3
