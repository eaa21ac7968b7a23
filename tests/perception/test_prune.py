"""ADMM channel pruning: projection, exact removal, real channel reduction."""

import torch

from cavshield.perception.data import generate_frames
from cavshield.perception.detector import Detector, PointPillars, collate_pillars
from cavshield.perception.prune import (
    ADMM,
    PruneConfig,
    count_parameters,
    hard_prune_indices,
    project_channels,
    prune_detector,
    remove_channels,
)
from cavshield.perception.train import load_detector, save_detector
from cavshield.perception.voxel import voxelize
from tests.perception._tiny import TINY_DETECTOR, TINY_LIDAR, assert_admm_reaches_the_constraint_set


def test_projection_keeps_largest_norm_rows():
    """Π_S keeps exactly the k rows of largest L2 norm and zeroes the rest (Euclidean projection)."""
    rows = torch.tensor([[3.0, 0], [0.1, 0.1], [0, -2.0], [1.0, 1.0]])
    out = project_channels(rows, 2)
    assert torch.equal(out, torch.tensor([[3.0, 0], [0, 0], [0, -2.0], [0, 0]]))


def _randomised_model():
    torch.manual_seed(0)
    m = PointPillars(TINY_DETECTOR)
    for mod in m.modules():
        if isinstance(mod, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            mod.running_mean.uniform_(-0.1, 0.1)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
            mod.bias.data.uniform_(-0.2, 0.2)
    return m.eval()


def test_removal_after_hard_projection_preserves_outputs():
    """Zeroing channels (filter + BN scale/shift) then removing them with torch-pruning leaves outputs unchanged."""
    m = _randomised_model()
    frames = generate_frames(2, 5, camera=None, lidar=TINY_LIDAR)
    inputs = collate_pillars([voxelize(f.cloud, TINY_DETECTOR.pillars) for f in frames], TINY_DETECTOR)
    drops = hard_prune_indices(m, 0.5)
    with torch.no_grad():
        before = m(*inputs)
    n_before = count_parameters(m)
    config = remove_channels(m, drops)
    with torch.no_grad():
        after = m(*inputs)
    assert count_parameters(m) < 0.5 * n_before
    assert config.block_channels == ((4, 4), (8,), (8,)) and config.up_channels == (4, 4, 4)
    assert config.pfn_channels == 4 and m.pfn_linear.out_features == 4
    for a, b in zip(before, after):
        assert a.shape == b.shape and torch.allclose(a, b, atol=1e-5)


def test_admm_pulls_weights_onto_the_constraint_set():
    """The proximal term drives the primal residual ‖W − Z‖²/‖W‖² down while ρ grows."""
    m = _randomised_model()
    admm = ADMM(m, 0.5, rho=1.0)
    assert_admm_reaches_the_constraint_set(m, admm)


def test_prune_detector_end_to_end(tmp_path):
    """prune_detector shrinks every pruned layer, keeps output shapes and round-trips through a checkpoint."""
    frames = generate_frames(4, 6, camera=None, lidar=TINY_LIDAR)
    det = Detector(TINY_DETECTOR, _randomised_model())
    pruned, report = prune_detector(det, frames, PruneConfig(keep_ratio=0.5, admm_epochs=1, finetune_epochs=1))
    assert report["widths_after"] == [[4], [4, 4], [8], [8], [4, 4, 4]]
    inputs = collate_pillars([voxelize(frames[0].cloud, TINY_DETECTOR.pillars)], TINY_DETECTOR)
    with torch.no_grad():
        a, b = det.model(*inputs), pruned.model(*inputs)
    assert [x.shape for x in a] == [x.shape for x in b]
    path = tmp_path / "p.pt"
    save_detector(path, pruned)
    again = load_detector(path)
    assert again.config.block_channels == ((4, 4), (8,), (8,)) and again.config.pfn_channels == 4
