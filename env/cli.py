"""``cavshield simulate``: run a scenario with HDVs on IDM + MOBIL and CAVs keeping lane with car following.

CAVs propose KL at every decision; their longitudinal car-following acceleration goes through the shield
hook every control step: ``cavshield.env.safety.proven_shield.ShieldedHook`` (the proven shield) when that module is
installed, else the :class:`cavshield.env.safety.hook.Unshielded` pass-through, announced as ``UNSHIELDED``.
When the shield is present its ground-truth audit counts unsafe executed actions every step, and the
control steps CAVs spend outside the shield's invariant (a start too dense for D_s is warned about:
there the shield can only brake, and its guarantee does not yet hold).

Prints a metrics table (episode means over the batch) and, with ``--json PATH``, writes the metrics
atomically (temp file + ``os.replace``) into a folder that must exist; ``--video PATH.gif|.mp4`` writes the
top-down view of episode 0 (:mod:`cavshield.env.render`), one frame per control step.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from cavshield.shield.files import require_parent_folder, write_json_atomic

#: Default episode length: 60 s of traffic at dt = 0.1 s. [steps]
DEFAULT_STEPS = 600


def register(subparsers) -> None:
    """Add the ``simulate`` sub-command."""
    parser = subparsers.add_parser(
        "simulate",
        help="run a traffic scenario (HDVs: IDM + MOBIL; CAVs: lane keeping through the shield)",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("--scenario", default="freeway", choices=["freeway"], help="scenario name")
    parser.add_argument("--cav-ratio", type=float, default=0.5, help="CAVs / all vehicles, in [0, 1]")
    parser.add_argument("--density", type=float, default=0.3, help="vehicles per 10 m of road (all lanes)")
    parser.add_argument("--n-vehicles", type=int, default=30, help="vehicles on the ring")
    parser.add_argument("--lanes", type=int, default=3, help="number of lanes")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="control steps of 0.1 s")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--batch", type=int, default=1, help="independent episodes run side by side")
    parser.add_argument(
        "--hard-brake-rate",
        type=float,
        default=0.0,
        help="stochastic HDV hard-braking events per vehicle and second (stress test)",
    )
    parser.add_argument(
        "--comfort-threshold",
        type=float,
        default=None,
        help="comfort threshold Θ on |dv/dt| [m/s^2] (default cavshield.env.metrics.COMFORT_THRESHOLD = 2)",
    )
    parser.add_argument(
        "--reward-weight",
        type=float,
        default=None,
        help="w in the reward w*v + c [s/m] (default cavshield.env.metrics.REWARD_WEIGHT = 0.1)",
    )
    parser.add_argument(
        "--unshielded", action="store_true", help="use the Unshielded pass-through even if the shield is installed"
    )
    parser.add_argument("--json", metavar="PATH", default=None, help="write the metrics as JSON")
    parser.add_argument(
        "--video", metavar="PATH", default=None, help="write a top-down video of episode 0 (.gif or .mp4)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.set_defaults(func=run_simulate)


def _load_shield(force_unshielded: bool, sim_config=None):
    """(hook, audit function or None, label): the shield if installed, else the Unshielded pass-through."""
    from cavshield.env.safety.hook import Unshielded

    if not force_unshielded:
        try:
            from cavshield.env.safety.proven_shield import ShieldedHook, audit_executed_actions
        except ModuleNotFoundError as error:
            if error.name != "cavshield.env.safety.proven_shield":
                raise
        else:
            from cavshield.shield.params import ShieldParams

            params = ShieldParams()
            hook = ShieldedHook(params, sim_config=sim_config)
            return (
                hook,
                (lambda s, nb, out: audit_executed_actions(s, nb, out, params)),
                "shielded (cavshield.env.safety.proven_shield.ShieldedHook)",
            )
    return Unshielded(), None, "UNSHIELDED"


def _json_value(value):
    value = float(value)
    return value if math.isfinite(value) else None


def run_simulate(args: argparse.Namespace) -> int:
    """Handler of ``cavshield simulate``; returns the exit status."""
    import numpy as np
    from tqdm import tqdm

    from cavshield.env.metrics import COMFORT_THRESHOLD, REWARD_WEIGHT, EpisodeAccumulator, step_metrics
    from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
    from cavshield.env.simulator import SimConfig, step

    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")
    if not 0.0 <= args.cav_ratio <= 1.0:
        raise ValueError(f"--cav-ratio must be in [0, 1], got {args.cav_ratio}")
    if not (math.isfinite(args.density) and args.density > 0):
        raise ValueError(f"--density must be > 0, got {args.density}")
    if args.json:
        require_parent_folder(args.json, "--json")
    video = None
    if args.video:
        from cavshield.env.render import VideoWriter

        video = VideoWriter(args.video, fps=1.0 / SimConfig().dt)
    threshold = COMFORT_THRESHOLD if args.comfort_threshold is None else args.comfort_threshold
    weight = REWARD_WEIGHT if args.reward_weight is None else args.reward_weight
    if not (math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"--comfort-threshold must be > 0, got {threshold}")
    if not math.isfinite(weight):
        raise ValueError(f"--reward-weight must be finite, got {weight}")
    freeway = FreewayConfig(
        n_vehicles=args.n_vehicles, cav_ratio=args.cav_ratio, density=args.density, n_lanes=args.lanes
    )
    sim = SimConfig(n_lanes=args.lanes, hard_brake_rate=args.hard_brake_rate)
    hook, audit, label = _load_shield(args.unshielded, sim)
    rng = np.random.default_rng(args.seed)
    state = initial_state(freeway, args.batch, rng)
    proposed = np.zeros(state.shape, dtype=np.int64)  # CAVs keep lane (KL = 0)
    accumulator = EpisodeAccumulator(args.batch, freeway.n_vehicles)
    print(
        f"cavshield simulate: {args.scenario}, N={freeway.n_vehicles} ({freeway.n_cav} CAVs), "
        f"rho={freeway.density} veh/10 m, ring {freeway.road_length:.1f} m, {freeway.n_lanes} lanes, "
        f"batch {args.batch}, {args.steps} steps of {sim.dt} s, seed {args.seed}, CAV hook: {label}"
    )
    if label == "UNSHIELDED":
        print("WARNING: UNSHIELDED run - CAV actions are not checked by any shield (no safety claim).")
    neighbours = None
    outside_steps = 0  # CAV control steps spent outside the shield's invariant (all CAVs, all episodes)
    if video is not None:
        from cavshield.env.render import renderer_for

        renderer = renderer_for(freeway.road)
        video.append(renderer.render(state))
    started = time.perf_counter()
    for k in tqdm(range(args.steps), desc="simulate", unit="step", disable=args.no_progress, file=sys.stderr):
        before = state
        state, info = step(state, proposed, sim, rng, hook, neighbours=neighbours)
        neighbours = info.neighbours_after
        unsafe = None
        if audit is not None:
            checked = audit(before, info.neighbours, info.shield_output)
            unsafe = checked.unsafe
            outside_steps += int(checked.outside_invariant.sum())
            if k == 0 and checked.outside_invariant.any():
                tqdm.write(
                    f"WARNING: {int(checked.outside_invariant.sum())} CAV(s) start outside the shield's invariant "
                    f"(density {freeway.density} leaves headways too short for D_s = {freeway.shield.min_headway} m); "
                    "the shield can only brake them (ES), and no safety claim holds until they are back inside",
                    file=sys.stdout,
                )
        if video is not None:  # every control step: the video plays in real time at 1 / dt frames/s
            out = info.shield_output
            video.append(
                renderer.render(state, emergency=out.emergency[0], override=out.changed[0], neighbours=neighbours)
            )
        accumulator.add(
            step_metrics(state, info, unsafe=unsafe, comfort_threshold=threshold, reward_weight=weight),
            collided=info.collision,
        )
    elapsed = time.perf_counter() - started
    if video is not None:
        video.close()
        print(f"video of episode 0 written to {args.video} ({video.frames} frames)")
    summary = accumulator.summary()
    rows = [
        ("average velocity [m/s]", summary["mean_speed"].mean()),
        ("average velocity [mph]", summary["mean_speed_mph"].mean()),
        (f"average comfort [0-3] (theta={threshold:g} m/s^2)", summary["comfort"].mean()),
        (f"reward w*v+c (w={weight:g} s/m)", summary["reward"].mean()),
        ("traffic flow rho*v", summary["flow"].mean()),
        ("min CAV headway [m]", summary["min_headway"].min()),
        ("min headway, all [m]", summary["min_headway_all"].min()),
        ("episodes with a collision", int(summary["collision"].sum())),
        ("episodes with CAV-at-fault collision", int(summary["cav_at_fault_collision"].sum())),
        ("collision onsets", int(summary["collision_onsets"].sum())),
        ("lane changes", int(summary["lane_changes"].sum())),
        ("CAV emergency stops (step count)", int(summary["es_count"].sum())),
        ("shield interventions", int(summary["interventions"].sum())),
        ("unsafe actions executed" + ("" if audit else " (no audit: UNSHIELDED)"), int(summary["unsafe"].sum())),
    ]
    if audit is not None:
        rows.append(("CAV steps outside the invariant", outside_steps))
    width = max(len(name) for name, _ in rows)
    print(f"{'metric':<{width}}  value")
    for name, value in rows:
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"{name:<{width}}  {shown}")
    print(
        f"simulated {args.batch * args.steps * freeway.n_vehicles / elapsed:,.0f} vehicle-steps/s "
        f"({elapsed:.2f} s wall)"
    )
    if args.json:
        payload = {
            "scenario": args.scenario,
            "cav_ratio": args.cav_ratio,
            "density": args.density,
            "n_vehicles": freeway.n_vehicles,
            "n_cav": freeway.n_cav,
            "lanes": freeway.n_lanes,
            "steps": args.steps,
            "dt": sim.dt,
            "seed": args.seed,
            "batch": args.batch,
            "hook": label,
            "hard_brake_rate": args.hard_brake_rate,
            "comfort_threshold": threshold,
            "reward_weight": weight,
            "per_episode": {
                key: [_json_value(v) for v in np.asarray(val, dtype=float)] for key, val in summary.items()
            },
            "batch_mean": {
                key: _json_value(np.mean(np.asarray(val, dtype=float)))
                for key, val in summary.items()
                if key not in ("min_headway", "min_headway_all")
            },
            "min_headway": _json_value(summary["min_headway"].min()),
            "min_headway_all": _json_value(summary["min_headway_all"].min()),
            "table": {name: _json_value(value) for name, value in rows},
            "outside_invariant_steps": outside_steps if audit is not None else None,
        }
        write_json_atomic(args.json, payload)
        print(f"metrics written to {args.json}")
    return 0
