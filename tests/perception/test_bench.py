"""cavshield.perception.bench smoke test on tiny stored models."""

import json

from cavshield.perception import bench
from cavshield.perception.detector import Detector
from cavshield.perception.lane_prune import LanePruneConfig, pruned_lane_config
from cavshield.perception.lanes import LaneDetector
from cavshield.perception.train import save_detector, save_lanes
from tests.perception._tiny import TINY_DETECTOR, TINY_LANES


def test_bench_runs_on_stored_models(tmp_path, capsys):
    """With the three models present the bench evaluates, times and writes every figure to JSON."""
    save_lanes(tmp_path / "lanes.pt", LaneDetector(TINY_LANES))
    save_lanes(tmp_path / "lanes_pruned.pt", LaneDetector(pruned_lane_config(TINY_LANES, LanePruneConfig())))
    save_detector(tmp_path / "detector.pt", Detector(TINY_DETECTOR))
    save_detector(tmp_path / "detector_pruned.pt", Detector(TINY_DETECTOR))
    out = tmp_path / "b.json"
    assert (
        bench.main(
            [
                "--models",
                str(tmp_path),
                "--heldout",
                "3",
                "--repeats",
                "1",
                "--threads",
                "1",
                "--no-progress",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert set(result["checks"]) and "speedup_net" in result and "1" in result["by_threads"]
    assert "shared-vision step" in capsys.readouterr().out
