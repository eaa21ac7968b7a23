"""Tiny configurations and checks shared by the perception tests (fast on one core)."""

from cavshield.perception.detector import DetectorConfig
from cavshield.perception.lanes import LaneConfig
from cavshield.perception.sensors import CameraConfig, LidarConfig
from cavshield.perception.voxel import PillarConfig

TINY_LIDAR = LidarConfig(n_beams=32, n_azimuth=512)
TINY_CAMERA = CameraConfig(height_px=48, width_px=128)
TINY_PILLARS = PillarConfig(
    x_range=(0.0, 20.48), y_range=(-5.12, 5.12), pillar_size=0.32, max_pillars=2000, max_points=16
)
TINY_DETECTOR = DetectorConfig(
    pillars=TINY_PILLARS, pfn_channels=8, block_channels=((8, 8), (16,), (16,)), up_channels=(8, 8, 8)
)
TINY_LANES = LaneConfig(camera=TINY_CAMERA, griding_num=32, channels=(8, 8, 16, 16), hidden=32)


def assert_admm_reaches_the_constraint_set(model, admm) -> None:
    """Eight rounds of 20 SGD steps on the augmented term alone, each followed by a Z/U update with ρ × 1.3,
    cut the primal residual ‖W − Z‖²/‖W‖² below 5 % of its first value."""
    import torch

    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    admm.update(1.0)
    r0 = admm.primal_residual()
    for _ in range(8):  # W-step (descent on the augmented term), then Z/U updates
        for _ in range(20):
            opt.zero_grad()
            admm.penalty().backward()
            opt.step()
        admm.update(1.3)
    assert admm.primal_residual() < 0.05 * r0
