"""``cavshield perception generate|train|prune|evaluate``.

* ``generate --out DATA.npz [--frames N] [--seed S] [--sensors camera,lidar]`` renders a data set.
* ``train --model lanes|detector --out MODEL.pt [--data DATA.npz | --frames N --seed S] [--epochs E]``
  trains from scratch (defaults: :mod:`cavshield.perception.recipes`).
* ``prune --detector MODEL.pt | --lanes MODEL.pt --out PRUNED.pt [--data ...] [--keep-ratio r]`` runs
  ADMM pruning, physical channel removal and fine-tuning (for the lane net ``--keep-ratio`` is that of
  its conv groups; the hidden layer keeps the recipe's ratio).
* ``evaluate [--lanes L.pt] [--detector D.pt] [--data ...] [--json OUT.json] [--bounds B.json]`` prints
  lane accuracy, BEV/3D AP, fusion lane-index accuracy and the error quantiles; ``--bounds`` writes
  them as :class:`cavshield.perception.features.PerceptionBounds` (the shield's perception bounds).

Models are written atomically and read with ``torch.load(weights_only=True)``; a missing file, a
file that is not a checkpoint or a checkpoint of the wrong kind raises ``ValueError`` (exit status 2
with ``error: ...``).
"""

from __future__ import annotations

import json
from pathlib import Path


def register(subparsers) -> None:
    """Add the ``perception`` command and its sub-commands."""
    parser = subparsers.add_parser(
        "perception", help="synthetic sensors, lane net, pillar detector, pruning", description=__doc__.split("\n\n")[0]
    )
    sub = parser.add_subparsers(dest="perception_command", metavar="ACTION")
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])

    def data_args(p, frames_default):
        p.add_argument("--data", type=Path, help="data set written by `generate` (default: generate on the fly)")
        p.add_argument("--frames", type=int, default=frames_default, help="frames to generate when --data is absent")
        p.add_argument("--seed", type=int, default=None, help="data-set seed when --data is absent")
        p.add_argument("--no-progress", action="store_true", help="hide the progress bars")

    g = sub.add_parser("generate", help="render a synthetic camera + LIDAR data set")
    g.add_argument("--out", type=Path, required=True)
    g.add_argument("--frames", type=int, default=200)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--sensors", default="camera,lidar", help="comma-separated subset of camera,lidar")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(func=_generate)

    t = sub.add_parser("train", help="train the lane net or the detector from scratch")
    t.add_argument("--model", choices=("lanes", "detector"), required=True)
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--epochs", type=int, default=None)
    t.add_argument("--threads", type=int, default=1)
    data_args(t, None)
    t.set_defaults(func=_train)

    p = sub.add_parser("prune", help="ADMM channel pruning + removal + fine-tuning of a detector or lane net")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--detector", type=Path)
    which.add_argument("--lanes", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--keep-ratio", type=float, default=None)
    p.add_argument("--admm-epochs", type=int, default=None)
    p.add_argument("--finetune-epochs", type=int, default=None)
    p.add_argument("--threads", type=int, default=1)
    data_args(p, None)
    p.set_defaults(func=_prune)

    e = sub.add_parser("evaluate", help="accuracy, AP, fusion lane index and error bounds on held-out frames")
    e.add_argument("--lanes", type=Path)
    e.add_argument("--detector", type=Path)
    e.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    e.add_argument("--bounds", type=Path, help="write the measured PerceptionBounds (needs both models) as JSON")
    data_args(e, 200)
    e.set_defaults(func=_evaluate)


def _check_counts(args, least: dict[str, int]) -> None:
    """Raise ``ValueError`` naming the flag when a count flag given on the command line is below its least value
    (``least``: destination → least value)."""
    for dest, low in least.items():
        value = getattr(args, dest, None)
        if value is not None and value < low:
            raise ValueError(f"--{dest.replace('_', '-')} must be >= {low}, got {value}")


def _check_out(path: Path) -> None:
    if not path.parent.exists():
        raise ValueError(f"output directory {path.parent} does not exist")


def _frames(args, default_frames: int, default_seed: int, camera: bool, lidar: bool):
    from cavshield.perception.data import generate_frames, load_frames
    from cavshield.perception.sensors import CameraConfig, LidarConfig

    if args.data is not None:
        frames = load_frames(args.data)
        if camera and frames[0].image is None:
            raise ValueError(f"{args.data} has no camera images")
        if lidar and frames[0].cloud is None:
            raise ValueError(f"{args.data} has no LIDAR clouds")
        return frames
    n = args.frames if args.frames is not None else default_frames
    seed = args.seed if args.seed is not None else default_seed
    if n < 1:
        raise ValueError(f"--frames must be >= 1, got {n}")
    return generate_frames(
        n,
        seed,
        camera=CameraConfig() if camera else None,
        lidar=LidarConfig() if lidar else None,
        progress=not args.no_progress,
    )


def _generate(args) -> int:
    from cavshield.perception.data import generate_frames, save_frames
    from cavshield.perception.sensors import CameraConfig, LidarConfig

    sensors = {s.strip() for s in args.sensors.split(",") if s.strip()}
    if not sensors or not sensors <= {"camera", "lidar"}:
        raise ValueError(f"--sensors must be a subset of camera,lidar, got {args.sensors!r}")
    _check_counts(args, {"frames": 1, "seed": 0})
    _check_out(args.out)
    frames = generate_frames(
        args.frames,
        args.seed,
        camera=CameraConfig() if "camera" in sensors else None,
        lidar=LidarConfig() if "lidar" in sensors else None,
        progress=not args.no_progress,
    )
    save_frames(args.out, frames)
    print(f"wrote {len(frames)} frames to {args.out}")
    return 0


def _train(args) -> int:
    import dataclasses
    import time

    from cavshield.perception import recipes
    from cavshield.perception.train import save_detector, save_lanes, train_detector, train_lanes

    _check_out(args.out)
    _check_counts(args, {"epochs": 1, "threads": 1, "frames": 1, "seed": 0})
    recipe = recipes.LANE_RECIPE if args.model == "lanes" else recipes.DETECTOR_RECIPE
    cfg = dataclasses.replace(
        recipe.train, threads=args.threads, epochs=args.epochs if args.epochs is not None else recipe.train.epochs
    )
    frames = _frames(args, recipe.frames, recipe.seed, camera=args.model == "lanes", lidar=args.model == "detector")
    start = time.perf_counter()
    if args.model == "lanes":
        model, history = train_lanes(frames, recipes.LANE_CONFIG, cfg, progress=not args.no_progress)
        save_lanes(args.out, model, {"history": history, "frames": len(frames)})
    else:
        model, history = train_detector(frames, recipes.DETECTOR_CONFIG, cfg, progress=not args.no_progress)
        save_detector(args.out, model, {"history": history, "frames": len(frames)})
    print(
        f"trained {args.model} in {time.perf_counter() - start:.0f} s; loss per epoch "
        + " ".join(f"{h:.3f}" for h in history)
        + f"; saved to {args.out}"
    )
    return 0


def _prune(args) -> int:
    import dataclasses

    from cavshield.perception import recipes
    from cavshield.perception.lane_prune import prune_lanes
    from cavshield.perception.prune import count_parameters, prune_detector
    from cavshield.perception.train import load_detector, load_lanes, save_detector, save_lanes

    _check_out(args.out)
    _check_counts(args, {"admm_epochs": 0, "finetune_epochs": 0, "threads": 1, "frames": 1, "seed": 0})
    if args.keep_ratio is not None and not 0.0 < args.keep_ratio <= 1.0:
        raise ValueError(f"--keep-ratio must be in (0, 1], got {args.keep_ratio}")
    lanes = args.lanes is not None
    # flag -> field of the pruning configuration (--keep-ratio is the lane net's conv_keep_ratio)
    fields = {"keep_ratio": "conv_keep_ratio" if lanes else "keep_ratio"}
    fields.update(admm_epochs="admm_epochs", finetune_epochs="finetune_epochs")
    if lanes:
        model, base, recipe, prune, save = (
            load_lanes(args.lanes),
            recipes.LANE_PRUNE_CONFIG,
            recipes.LANE_RECIPE,
            prune_lanes,
            save_lanes,
        )
    else:
        model, base, recipe, prune, save = (
            load_detector(args.detector),
            recipes.PRUNE_CONFIG,
            recipes.DETECTOR_RECIPE,
            prune_detector,
            save_detector,
        )
    changes = {"threads": args.threads}
    changes.update({field: getattr(args, flag) for flag, field in fields.items() if getattr(args, flag) is not None})
    cfg = dataclasses.replace(base, **changes)
    frames = _frames(args, recipe.frames, recipe.seed, camera=lanes, lidar=not lanes)
    pruned, report = prune(model, frames, cfg, progress=not args.no_progress)
    save(args.out, pruned, {"prune_report": json.dumps(report)})
    print(
        f"pruned {count_parameters(model.model)} -> {count_parameters(pruned.model)} parameters; "
        f"widths {report['widths_before']} -> {report['widths_after']}; saved to {args.out}"
    )
    return 0


def _evaluate(args) -> int:
    from cavshield.perception import recipes
    from cavshield.perception.data import atomic_write
    from cavshield.perception.evaluation import evaluate_detector, evaluate_fusion, evaluate_lanes
    from cavshield.perception.train import load_detector, load_lanes

    if args.lanes is None and args.detector is None:
        raise ValueError("give --lanes and/or --detector")
    _check_counts(args, {"frames": 1, "seed": 0})
    for path in (args.json, args.bounds):
        if path is not None:
            _check_out(path)
    if args.bounds is not None and (args.lanes is None or args.detector is None):
        raise ValueError("--bounds needs both --lanes and --detector")
    lanes = load_lanes(args.lanes) if args.lanes is not None else None
    detector = load_detector(args.detector) if args.detector is not None else None
    frames = _frames(args, 200, recipes.HELDOUT_SEED, camera=lanes is not None, lidar=detector is not None)
    out = {"frames": len(frames)}
    if lanes is not None:
        r = evaluate_lanes(lanes, frames)
        out["lane_accuracy"] = r["accuracy"]
        print(f"lane accuracy {100 * r['accuracy']:.2f} % (threshold {r['threshold_px']:.1f} px)")
    if detector is not None:
        r = evaluate_detector(detector, frames)
        out["detection_ap"] = r["ap"]
        print(
            f"detector AP@0.7: BEV AP11 {r['ap']['bev']['AP11']:.2f} AP_R40 {r['ap']['bev']['AP_R40']:.2f}; "
            f"3D AP11 {r['ap']['3d']['AP11']:.2f} AP_R40 {r['ap']['3d']['AP_R40']:.2f} ({r['n_gt']} vehicles)"
        )
    if lanes is not None and detector is not None:
        r = evaluate_fusion(lanes, detector, frames)
        out["fusion"] = r
        print(
            f"fusion lane index {100 * r['lane_accuracy']:.2f} % of {r['matched']} matched vehicles "
            f"(recall {100 * r['recall']:.1f} %); ego lane {100 * r['ego_lane_accuracy']:.1f} %"
        )
        for name, s in r["errors"].items():
            print(f"  |{name} error|: p50 {s['p50']:.3f}  p99 {s['p99']:.3f}  max {s['max']:.3f}")
        if args.bounds is not None:
            from cavshield.perception.features import PerceptionBounds

            PerceptionBounds.from_fusion_evaluation(r).save(args.bounds)
            print(f"wrote perception bounds to {args.bounds}")
    if args.json is not None:
        atomic_write(args.json, lambda tmp: Path(tmp).write_text(json.dumps(out, indent=2)))
    return 0
