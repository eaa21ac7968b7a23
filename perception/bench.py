"""Acceptance benchmark of the shared-vision stack: ``python -m cavshield.perception.bench [--json PATH]``.

Loads the four models from ``--models`` (``lanes.pt``, ``lanes_pruned.pt``, ``detector.pt``,
``detector_pruned.pt``), training any that is missing with the default recipes
(:mod:`cavshield.perception.recipes`; ``--retrain`` forces it), then on ``--heldout`` frames of the
held-out seed prints

* lane accuracy (TuSimple rule, threshold 20 px scaled to the image width) of the lane net and of the
  pruned lane net (the one of the shared-vision step) — target ≥ 95 % for the pruned one;
* detector BEV / 3D AP11 and AP_R40 at IoU 0.7, unpruned and pruned — target BEV AP_R40 ≥ 75,
  BEV and 3D AP_R40 drops ≤ 1 point;
* fusion lane-index accuracy (pruned detector) — target ≥ 95 %, and the perception error quantiles;
* speed with ``torch.set_num_threads(t)`` for each ``t`` of ``--threads`` (default ``1,2``; the first
  is the one checked against the targets), subnormal floats flushed, BatchNorm folded into the
  preceding layers of both detectors, medians over ``--repeats`` runs, the variants interleaved
  round-robin so that a load change on the shared machine hits all alike:
  detector network forward (pillar features → boxes' raw outputs) and end-to-end detection
  (voxelisation + network + decoding + NMS), unpruned vs pruned — target ratios ≥ 3.5 on the network
  and ≥ 3.0 end to end; lane net, unpruned vs pruned; whole shared-vision step (pruned lane net +
  pruned detector + fusion, the fast paths) — target ≥ 80 frames/s;
* the per-stage frame profile of :mod:`cavshield.perception.frame_profile` (voxelisation, pillar feature
  net, scatter, backbone, head, decoding, NMS, lane net, lane post-processing, fusion), unpruned vs
  pruned, reference vs fast paths, one thread, in the same run.

``--profile`` prints only that profile (no training, no evaluation; ``--profile-frames`` frames of the
held-out seed): with the four checkpoints in ``--models`` it uses them, otherwise freshly initialised
models of the recipes' architectures (the pruned detector with the widths of
:data:`cavshield.perception.frame_profile.PRUNED_CONFIG`, the pruned lane net with those of
:func:`cavshield.perception.lane_prune.pruned_lane_config`) and planted NMS candidates (see that module).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from cavshield.perception import frame_profile, recipes
from cavshield.perception.data import atomic_write, generate_frames
from cavshield.perception.detector import Detector, collate_pillars
from cavshield.perception.evaluation import evaluate_detector, evaluate_fusion, evaluate_lanes, shared_vision_step
from cavshield.perception.features import PerceptionBounds
from cavshield.perception.lane_prune import prune_lanes, pruned_lane_config
from cavshield.perception.lanes import LaneDetector
from cavshield.perception.prune import count_parameters, prune_detector
from cavshield.perception.train import load_detector, load_lanes, save_detector, save_lanes, train_detector, train_lanes
from cavshield.perception.voxel import voxelize

TARGETS = {
    "lane_accuracy": 95.0,
    "bev_ap_r40": 75.0,
    "fusion_lane": 95.0,
    "speedup": 3.5,
    "speedup_e2e": 3.0,
    "ap_drop": 1.0,
    "step_fps": 80.0,
}
MODEL_FILES = ("lanes.pt", "lanes_pruned.pt", "detector.pt", "detector_pruned.pt")


def interleaved_medians(fns: dict, repeats: int, warmup: int = 3, cpu: dict | None = None) -> dict:
    """Median wall time [s] of each callable, calls interleaved round-robin; with ``cpu`` (a dict) it
    also receives the median thread CPU time [s] of each (``time.thread_time``: on a shared machine
    the time this thread ran, without the waits for the other jobs' processes)."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times = {k: [] for k in fns}
    cpu_times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c = time.thread_time()
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
            cpu_times[k].append(time.thread_time() - c)
    if cpu is not None:
        cpu.update({k: float(np.median(v)) for k, v in cpu_times.items()})
    return {k: float(np.median(v)) for k, v in times.items()}


def ensure_models(models: Path, retrain: bool, progress: bool) -> tuple:
    """Load (or train and save) the lane net, the pruned lane net, the detector and the pruned
    detector; training times [s]."""
    models.mkdir(parents=True, exist_ok=True)
    timings = {}
    lane_path, lane_pruned_path, det_path, pruned_path = (models / n for n in MODEL_FILES)
    frames = None
    if retrain or not lane_path.exists():
        r = recipes.LANE_RECIPE
        t = time.perf_counter()
        frames = generate_frames(r.frames, r.seed, lidar=None, progress=progress)
        lanes, hist = train_lanes(frames, recipes.LANE_CONFIG, r.train, progress=progress)
        timings["lanes_train_s"] = time.perf_counter() - t
        save_lanes(lane_path, lanes, {"history": hist, "train_s": timings["lanes_train_s"]})
    if retrain or not lane_pruned_path.exists():
        r = recipes.LANE_RECIPE
        t = time.perf_counter()
        if frames is None:
            frames = generate_frames(r.frames, r.seed, lidar=None, progress=progress)
        lanes_pruned, report = prune_lanes(load_lanes(lane_path), frames, recipes.LANE_PRUNE_CONFIG, progress)
        timings["lanes_prune_s"] = time.perf_counter() - t
        save_lanes(
            lane_pruned_path, lanes_pruned, {"prune_report": json.dumps(report), "prune_s": timings["lanes_prune_s"]}
        )
    del frames
    det_frames = None
    if retrain or not det_path.exists():
        r = recipes.DETECTOR_RECIPE
        t = time.perf_counter()
        det_frames = generate_frames(r.frames, r.seed, camera=None, progress=progress)
        det, hist = train_detector(det_frames, recipes.DETECTOR_CONFIG, r.train, progress=progress)
        timings["detector_train_s"] = time.perf_counter() - t
        save_detector(det_path, det, {"history": hist, "train_s": timings["detector_train_s"]})
    detector = load_detector(det_path)
    if retrain or not pruned_path.exists():
        r = recipes.DETECTOR_RECIPE
        t = time.perf_counter()
        if det_frames is None:
            det_frames = generate_frames(r.frames, r.seed, camera=None, progress=progress)
        pruned, report = prune_detector(detector, det_frames, recipes.PRUNE_CONFIG, progress=progress)
        timings["prune_s"] = time.perf_counter() - t
        save_detector(pruned_path, pruned, {"prune_report": json.dumps(report), "prune_s": timings["prune_s"]})
    return load_lanes(lane_path), load_lanes(lane_pruned_path), detector, load_detector(pruned_path), timings


def run_profile(detector, pruned, lanes, lanes_pruned, frames, repeats: int, planted: bool) -> tuple[dict, str]:
    """Per-stage profile (one torch thread, subnormals flushed, both restored) and its table: the
    unpruned detector with the unpruned lane net, the pruned one with the pruned lane net."""
    previous_threads = torch.get_num_threads()
    torch.set_flush_denormal(True)
    torch.set_num_threads(1)
    try:
        result = frame_profile.profile_frames(
            {"unpruned": detector, "pruned": pruned},
            {"unpruned": lanes, "pruned": lanes_pruned},
            frames,
            repeats=repeats,
            planted=planted,
        )
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(previous_threads)
    flat = {f"{name}/{path}": v for (name, path), v in result.items()}
    return flat, frame_profile.format_profile(result)


def profile_main(args) -> int:
    """``--profile``: the per-stage profile alone (module docstring)."""
    paths = [args.models / n for n in MODEL_FILES]
    trained = all(p.exists() for p in paths)
    if trained:
        lanes, lanes_pruned = load_lanes(paths[0]), load_lanes(paths[1])
        detector, pruned = load_detector(paths[2]), load_detector(paths[3])
    else:
        torch.manual_seed(0)
        lanes = LaneDetector(recipes.LANE_CONFIG)
        lanes_pruned = LaneDetector(pruned_lane_config(recipes.LANE_CONFIG, recipes.LANE_PRUNE_CONFIG))
        detector = Detector(recipes.DETECTOR_CONFIG)
        pruned = Detector(frame_profile.PRUNED_CONFIG)
    for m in (lanes.model, lanes_pruned.model, detector.model, pruned.model):
        m.eval()
    frames = generate_frames(args.profile_frames, recipes.HELDOUT_SEED, camera=lanes.config.camera)
    flat, table = run_profile(detector, pruned, lanes, lanes_pruned, frames, args.repeats, planted=not trained)
    source = (
        f"trained models from {args.models}"
        if trained
        else "freshly initialised models (no checkpoints in --models), planted NMS candidates and true lane points"
    )
    print(
        f"perception frame profile — {len(frames)} held-out frames x {args.repeats} repeats, torch threads 1, "
        f"medians; {source}; parameters detector {count_parameters(detector.model)} / {count_parameters(pruned.model)}, "
        f"lane net {count_parameters(lanes.model)} / {count_parameters(lanes_pruned.model)}"
    )
    print(table)
    if args.json is not None:
        out = {"trained": trained, "frames": len(frames), "repeats": args.repeats, "profile_s": flat}
        atomic_write(args.json, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2)))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cavshield.perception.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", type=Path, default=Path("runs/perception"))
    parser.add_argument("--retrain", action="store_true")
    parser.add_argument("--heldout", type=int, default=200, help="held-out frames evaluated")
    parser.add_argument("--repeats", type=int, default=30, help="timed runs per variant")
    parser.add_argument(
        "--threads",
        default="1,2",
        help="comma-separated torch thread counts to time; the first one is checked "
        "(default 1: one intra-op thread per model, the second core free for the other "
        "stage or for the planner; 2 is timed and reported too)",
    )
    parser.add_argument("--json", type=Path)
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--profile", action="store_true", help="print only the per-stage frame profile")
    parser.add_argument("--profile-frames", type=int, default=10, help="held-out frames of the profile")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.profile_frames < 1:
        raise SystemExit("error: --repeats and --profile-frames must be >= 1")
    progress = not args.no_progress
    try:
        thread_counts = [int(t) for t in str(args.threads).split(",") if t.strip()]
    except ValueError as err:
        raise SystemExit(f"error: --threads must be comma-separated integers, got {args.threads!r}") from err
    if not thread_counts or min(thread_counts) < 1:
        raise SystemExit("error: --threads must list positive integers")
    if args.json is not None and not args.json.parent.exists():
        raise SystemExit(f"error: directory {args.json.parent} does not exist")
    if args.profile:
        return profile_main(args)

    lanes, lanes_pruned, detector, pruned, train_times = ensure_models(args.models, args.retrain, progress)
    frames = generate_frames(args.heldout, recipes.HELDOUT_SEED, camera=lanes.config.camera, progress=progress)

    lane_full = evaluate_lanes(lanes, frames)
    lane = evaluate_lanes(lanes_pruned, frames)
    det = evaluate_detector(detector, frames)["ap"]
    det_p = evaluate_detector(pruned, frames)["ap"]
    fusion = evaluate_fusion(lanes_pruned, pruned, frames)

    sample = frames[:10]
    vox = [voxelize(f.cloud, detector.config.pillars) for f in sample]
    inputs = [collate_pillars([v], detector.config) for v in vox]
    counter = {"i": 0}

    def nxt():
        counter["i"] = (counter["i"] + 1) % len(sample)
        return counter["i"]

    detector.model.eval()
    pruned.model.eval()
    # Subnormal activations are flushed to zero for both models alike (a standard inference setting;
    # without it a few subnormal values can slow a CPU conv several-fold).
    # (restored afterwards: it is process-wide CPU state that would break other code's float tests)
    previous_threads = torch.get_num_threads()
    torch.set_flush_denormal(True)
    try:
        timings = {}
        step_cpu = {}
        for threads in thread_counts:
            torch.set_num_threads(threads)
            with torch.no_grad():
                # Both networks run as their BatchNorm-folded inference copies (what detect() uses).
                net = interleaved_medians(
                    {
                        "unpruned": lambda: detector.inference_model(*inputs[nxt()]),
                        "pruned": lambda: pruned.inference_model(*inputs[nxt()]),
                    },
                    args.repeats,
                )
                e2e = interleaved_medians(
                    {
                        "unpruned": lambda: detector.detect([sample[nxt()].cloud]),
                        "pruned": lambda: pruned.detect([sample[nxt()].cloud]),
                        "lanes": lambda: lanes.detect(sample[nxt()].image[None]),
                        "lanes_pruned": lambda: lanes_pruned.detect(sample[nxt()].image[None]),
                        "step_unpruned": lambda: shared_vision_step(
                            lanes, detector, sample[nxt()].image, sample[nxt()].cloud
                        ),
                        "step": lambda: shared_vision_step(
                            lanes_pruned, pruned, sample[nxt()].image, sample[nxt()].cloud
                        ),
                    },
                    args.repeats,
                    cpu=step_cpu.setdefault(threads, {}),
                )
            timings[threads] = (net, e2e)
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(previous_threads)
    net, e2e = timings[thread_counts[0]]
    profile_s, profile_table = run_profile(detector, pruned, lanes, lanes_pruned, sample, args.repeats, planted=False)

    bev_drop = det["bev"]["AP_R40"] - det_p["bev"]["AP_R40"]
    drop_3d = det["3d"]["AP_R40"] - det_p["3d"]["AP_R40"]
    result = {
        "threads": thread_counts[0],
        "heldout_frames": len(frames),
        "train_times_s": train_times,
        "lane_accuracy_pct": 100 * lane_full["accuracy"],
        "lane_accuracy_pruned_pct": 100 * lane["accuracy"],
        "lane_threshold_px": lane["threshold_px"],
        "detector_ap": det,
        "pruned_detector_ap": det_p,
        "bev_ap_r40_drop": bev_drop,
        "3d_ap_r40_drop": drop_3d,
        "fusion_lane_accuracy_pct": 100 * fusion["lane_accuracy"],
        "fusion_recall_pct": 100 * fusion["recall"],
        "ego_lane_accuracy_pct": 100 * fusion["ego_lane_accuracy"],
        "perception_errors": fusion["errors"],
        "perception_bounds": (
            dataclasses.asdict(PerceptionBounds.from_fusion_evaluation(fusion)) if fusion["matched"] else None
        ),
        "params": {
            "lanes": count_parameters(lanes.model),
            "lanes_pruned": count_parameters(lanes_pruned.model),
            "detector": count_parameters(detector.model),
            "pruned_detector": count_parameters(pruned.model),
        },
        "pruned_widths": [list(b) for b in pruned.config.block_channels] + [list(pruned.config.up_channels)],
        "pruned_lane_widths": {
            "channels": list(lanes_pruned.config.channels),
            "mid_channels": list(lanes_pruned.config.block_mid_channels),
            "hidden": lanes_pruned.config.hidden,
        },
        "latency_s": {
            "detector_net": net["unpruned"],
            "pruned_net": net["pruned"],
            "detector_e2e": e2e["unpruned"],
            "pruned_e2e": e2e["pruned"],
            "lanes": e2e["lanes"],
            "lanes_pruned": e2e["lanes_pruned"],
            "shared_vision_step_unpruned": e2e["step_unpruned"],
            "shared_vision_step": e2e["step"],
        },
        "speedup_net": net["unpruned"] / net["pruned"],
        "speedup_e2e": e2e["unpruned"] / e2e["pruned"],
        "fps": {
            "lanes": 1 / e2e["lanes"],
            "lanes_pruned": 1 / e2e["lanes_pruned"],
            "shared_vision_step_unpruned": 1 / e2e["step_unpruned"],
            "detector": 1 / e2e["unpruned"],
            "pruned_detector": 1 / e2e["pruned"],
            "shared_vision_step": 1 / e2e["step"],
        },
    }
    result["profile_s"] = profile_s
    result["thread_cpu_s"] = step_cpu[thread_counts[0]]
    checks = {
        "pruned lane net accuracy >= 95 %": result["lane_accuracy_pruned_pct"] >= TARGETS["lane_accuracy"],
        "detector BEV AP_R40@0.7 >= 75": det["bev"]["AP_R40"] >= TARGETS["bev_ap_r40"],
        "fusion lane index >= 95 %": result["fusion_lane_accuracy_pct"] >= TARGETS["fusion_lane"],
        "pruned net >= 3.5x faster": result["speedup_net"] >= TARGETS["speedup"],
        "pruned detector end to end >= 3.0x faster": result["speedup_e2e"] >= TARGETS["speedup_e2e"],
        "BEV AP_R40 drop <= 1 point": bev_drop <= TARGETS["ap_drop"],
        "3D AP_R40 drop <= 1 point": drop_3d <= TARGETS["ap_drop"],
        "shared-vision step >= 80 frames/s": result["fps"]["shared_vision_step"] >= TARGETS["step_fps"],
    }
    result["checks"] = checks
    result["by_threads"] = {
        str(t): {
            "detector_net_s": n["unpruned"],
            "pruned_net_s": n["pruned"],
            "speedup_net": n["unpruned"] / n["pruned"],
            "speedup_e2e": e["unpruned"] / e["pruned"],
            "lanes_fps": 1 / e["lanes"],
            "lanes_pruned_fps": 1 / e["lanes_pruned"],
            "step_fps": 1 / e["step"],
        }
        for t, (n, e) in timings.items()
    }

    L = result["latency_s"]
    print(
        f"perception bench — {len(frames)} held-out frames (seed {recipes.HELDOUT_SEED}), "
        f"torch threads {thread_counts[0]} (checked), also timed: {thread_counts[1:]}"
    )
    print(
        f"  lane accuracy          {result['lane_accuracy_pct']:6.2f} %  pruned {result['lane_accuracy_pruned_pct']:6.2f} %"
        f"  (TuSimple rule, {lane['threshold_px']:.1f} px)"
    )
    for name, ap in (("detector", det), ("pruned detector", det_p)):
        print(
            f"  {name:<22} BEV AP11 {ap['bev']['AP11']:6.2f}  AP_R40 {ap['bev']['AP_R40']:6.2f} | "
            f"3D AP11 {ap['3d']['AP11']:6.2f}  AP_R40 {ap['3d']['AP_R40']:6.2f}   (IoU 0.7)"
        )
    print(f"  AP_R40 drop            BEV {bev_drop:6.2f} points | 3D {drop_3d:6.2f} points")
    print(
        f"  fusion lane index      {result['fusion_lane_accuracy_pct']:6.2f} %  of {fusion['matched']} matched "
        f"vehicles (recall {result['fusion_recall_pct']:.1f} %), ego lane {result['ego_lane_accuracy_pct']:.1f} %"
    )
    for name, s in fusion["errors"].items():
        print(f"    |{name:<8} error| p50 {s['p50']:.3f}  p99 {s['p99']:.3f}  max {s['max']:.3f}")
    print(
        f"  parameters             lanes {result['params']['lanes']}, detector {result['params']['detector']}, "
        f"pruned {result['params']['pruned_detector']}  widths {result['pruned_widths']}"
    )
    print(
        f"                         lanes pruned {result['params']['lanes_pruned']}  widths {result['pruned_lane_widths']}"
    )
    print(
        f"  detector net           {1e3 * L['detector_net']:7.1f} ms   pruned {1e3 * L['pruned_net']:7.1f} ms   "
        f"speed-up {result['speedup_net']:.2f}x"
    )
    print(
        f"  detector end-to-end    {1e3 * L['detector_e2e']:7.1f} ms   pruned {1e3 * L['pruned_e2e']:7.1f} ms   "
        f"speed-up {result['speedup_e2e']:.2f}x"
    )
    print(
        f"  lane net               {1e3 * L['lanes']:7.1f} ms   pruned {1e3 * L['lanes_pruned']:7.1f} ms   "
        f"speed-up {L['lanes'] / L['lanes_pruned']:.2f}x"
    )
    print(
        f"  shared-vision step     {1e3 * L['shared_vision_step_unpruned']:7.1f} ms   "
        f"pruned {1e3 * L['shared_vision_step']:7.1f} ms   "
        f"{result['fps']['shared_vision_step']:.1f} frames/s  (pruned lane net + pruned detector + fusion)"
    )
    C = result["thread_cpu_s"]
    print(
        f"  thread CPU time        step {1e3 * C['step_unpruned']:7.1f} ms   pruned {1e3 * C['step']:7.1f} ms   "
        f"{1 / C['step']:.1f} frames/s  (lane net {1e3 * C['lanes']:.1f} -> {1e3 * C['lanes_pruned']:.1f} ms; "
        f"detector end to end {1e3 * C['unpruned']:.1f} -> {1e3 * C['pruned']:.1f} ms)"
    )
    for t, r in result["by_threads"].items():
        print(
            f"  threads={t}: net {1e3 * r['detector_net_s']:.1f} -> {1e3 * r['pruned_net_s']:.1f} ms "
            f"({r['speedup_net']:.2f}x), end-to-end {r['speedup_e2e']:.2f}x, lane net {r['lanes_fps']:.1f} -> "
            f"{r['lanes_pruned_fps']:.1f} frames/s, shared-vision step {r['step_fps']:.1f} frames/s"
        )
    print("  frame profile (threads 1, medians; the models' own boxes reach NMS):")
    print(profile_table)
    for k, v in train_times.items():
        print(f"  {k:<22} {v:7.0f} s")
    for k, ok in checks.items():
        print(f"  [{'PASS' if ok else 'MISS'}] {k}")
    if args.json is not None:
        atomic_write(args.json, lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
