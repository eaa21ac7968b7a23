"""Per-stage frame profile: every stage timed, derived rows consistent, planted candidates realistic."""

import json

import numpy as np
import torch

from cavshield.perception import bench
from cavshield.perception import frame_profile as pf
from cavshield.perception.data import generate_frames
from cavshield.perception.detector import Detector
from cavshield.perception.lane_prune import LanePruneConfig, pruned_lane_config
from cavshield.perception.lanes import LaneDetector
from cavshield.perception.train import save_detector, save_lanes
from tests.perception._tiny import TINY_CAMERA, TINY_DETECTOR, TINY_LANES, TINY_LIDAR


def _frames(n=2):
    return generate_frames(n, 5, camera=TINY_CAMERA, lidar=TINY_LIDAR)


def test_planted_candidates_cluster_on_visible_vehicles():
    """Planted candidates: at most pre_nms, scores in (threshold, 1], each centred within 1 m of a visible vehicle."""
    det = Detector(TINY_DETECTOR)
    for f in _frames(3):
        boxes, scores = pf.planted_candidates(f, det, np.random.default_rng(0))
        assert len(boxes) == len(scores) <= TINY_DETECTOR.pre_nms
        assert np.all(scores > TINY_DETECTOR.score_threshold) and np.all(scores <= 1.0)
        assert np.all(np.diff(scores) <= 0)
        gt = f.scene.boxes[f.box_points >= pf.PLANTED_MIN_POINTS]
        if len(boxes):
            d = np.hypot(boxes[:, None, 0] - gt[None, :, 0], boxes[:, None, 1] - gt[None, :, 1]).min(axis=1)
            assert np.all(d < 1.0)


def test_summary_is_the_median_of_stages_and_of_per_call_sums():
    """Three calls with stage times k·(1, 2, 3) ms...: each stage's median is the middle call's; a derived
    row is the median of the per-call sums (here the middle call's sum)."""
    rows = [{s: k * (i + 1) * 1e-3 for i, s in enumerate(pf.STAGES)} for k in (1.0, 3.0, 2.0)]
    med = pf.summarise(rows)
    for i, s in enumerate(pf.STAGES):
        assert np.isclose(med[s], 2.0 * (i + 1) * 1e-3)
    for row, parts in pf.DERIVED.items():
        assert np.isclose(med[row], 2.0 * sum(pf.STAGES.index(s) + 1 for s in parts) * 1e-3)


def test_profile_times_every_stage_of_every_variant():
    """Every variant (detector x path) gets every stage (>= 0 s) and the table names every row."""
    torch.manual_seed(0)
    dets = {"unpruned": Detector(TINY_DETECTOR), "pruned": Detector(TINY_DETECTOR)}
    lanes = LaneDetector(TINY_LANES)
    result = pf.profile_frames(dets, lanes, _frames(), repeats=2, planted=True, warmup=1)
    assert set(result) == {(n, p) for n in dets for p in ("reference", "fast")}
    for med in result.values():
        assert all(med[s] >= 0 for s in pf.STAGES)
    table = pf.format_profile(result)
    for row in list(pf.STAGES) + list(pf.DERIVED):
        assert row in table


def test_bench_profile_flag_runs_alone(tmp_path, capsys):
    """`bench --profile` with stored models prints the stage table and writes the medians to JSON."""
    save_lanes(tmp_path / "lanes.pt", LaneDetector(TINY_LANES))
    save_lanes(tmp_path / "lanes_pruned.pt", LaneDetector(pruned_lane_config(TINY_LANES, LanePruneConfig())))
    save_detector(tmp_path / "detector.pt", Detector(TINY_DETECTOR))
    save_detector(tmp_path / "detector_pruned.pt", Detector(TINY_DETECTOR))
    out = tmp_path / "p.json"
    args = ["--models", str(tmp_path), "--profile", "--profile-frames", "1", "--repeats", "1", "--json", str(out)]
    assert bench.main(args) == 0
    text = capsys.readouterr().out
    assert "trained models" in text and "NMS" in text and "frame (shared-vision step)" in text
    data = json.loads(out.read_text())
    assert data["trained"] and set(data["profile_s"]) == {
        f"{n}/{p}" for n in ("unpruned", "pruned") for p in ("reference", "fast")
    }
