"""The handlers of ``cavshield simulate`` (flags registered in :mod:`cavshield.env.cli`; behaviour described there).

:func:`run_simulate` runs one scenario batch and prints its metrics table; :func:`run_sweep_command` runs the
``--sweep`` grid of :mod:`cavshield.env.sweep`; :func:`run_compare_v2v` prints the ``--compare-v2v`` table.
Configuration errors name the flag (:func:`flag_message`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from cavshield.shield.files import require_parent_folder, write_json_atomic

#: Default episode length: 60 s of traffic at dt = 0.1 s. [steps]
DEFAULT_STEPS = 600
#: Default episode length of a sweep: 120 s, so that the start-up transient weighs little. [steps]
DEFAULT_SWEEP_STEPS = 1200
#: Default episodes per sweep cell (the batch; standard errors are over them).
DEFAULT_SWEEP_EPISODES = 8
#: Configuration fields set by ``simulate``'s flags, as the configurations' checks name them.
CONFIG_FLAGS = {
    "FreewayConfig.n_vehicles": "--n-vehicles",
    "FreewayConfig.cav_ratio": "--cav-ratio",
    "FreewayConfig.density": "--density",
    "FreewayConfig.n_lanes": "--lanes",
    "SimConfig.n_lanes": "--lanes",
    "SimConfig.hard_brake_rate": "--hard-brake-rate",
}


def flag_message(message: str) -> str:
    """``message`` with each configuration field of :data:`CONFIG_FLAGS` replaced by its flag.

    >>> flag_message("FreewayConfig.density 3.0 is too high")
    '--density 3.0 is too high'
    """
    for name, option in CONFIG_FLAGS.items():
        message = message.replace(name, option)
    return message


def shield_config_of(args: argparse.Namespace):
    """The :class:`cavshield.shield.config.ShieldConfig` of ``--shield-config`` and ``--no-declared-brake``."""
    import dataclasses

    from cavshield.shield.config import load_shield_config

    config = load_shield_config(args.shield_config, flag="--shield-config")
    if args.no_declared_brake:
        config = dataclasses.replace(config, shield=dataclasses.replace(config.shield, use_declared_brake=False))
    return config


def _load_shield(force_unshielded: bool, sim_config=None, config=None, visibility=None):
    """(hook, audit function or None, label): the shield if installed, else the Unshielded pass-through.

    The audit is ``audit(state, neighbours, output, broadcast)``: with the broadcast's declared leader bounds.
    """
    from cavshield.env.safety.hook import Unshielded

    if not force_unshielded:
        try:
            from cavshield.env.safety.audit import audit_executed_actions
            from cavshield.env.safety.proven_shield import ShieldedHook
            from cavshield.env.safety.shield_inputs import declared_leader_brake
        except ModuleNotFoundError as error:
            if error.name != "cavshield.env.safety.proven_shield":
                raise
        else:
            from cavshield.shield.config import ShieldConfig

            config = ShieldConfig() if config is None else config
            params = config.shield
            hook = ShieldedHook(params, config.bounds, sim_config=sim_config, visibility=visibility)
            return (
                hook,
                (
                    lambda s, nb, out, bc=None: audit_executed_actions(
                        s, nb, out, params, declared_leader_brake(s, nb, bc, params), planned=hook.planned_changes
                    )
                ),
                "shielded (cavshield.env.safety.proven_shield.ShieldedHook)",
            )
    brake_max = 6.0 if config is None else config.shield.brake_ego
    return Unshielded(brake_max=brake_max), None, "UNSHIELDED"


def _json_value(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _float_list(flag: str, text: str) -> tuple[float, ...]:
    """Parse ``"0,0.5,1"``; a bad item raises ValueError naming the flag."""
    values = []
    for item in str(text).split(","):
        try:
            value = float(item)
        except ValueError:
            raise ValueError(f"{flag}: {item!r} is not a number (expected a comma list such as 0.3,0.6,0.9)") from None
        if not math.isfinite(value):
            raise ValueError(f"{flag}: {item!r} is not finite")
        values.append(value)
    return tuple(values)


def _parse_sweep(text: str) -> tuple[float, ...]:
    """``cav_ratio=R1,R2,...`` -> the ratios (validated: each in [0, 1], no repeats)."""
    name, sep, values = str(text).partition("=")
    if not sep or name.strip() != "cav_ratio":
        raise ValueError(f"--sweep must be cav_ratio=R1,R2,... (the density grid is --density), got {text!r}")
    ratios = _float_list("--sweep cav_ratio", values)
    for r in ratios:
        if not 0.0 <= r <= 1.0:
            raise ValueError(f"--sweep cav_ratio: each ratio must be in [0, 1], got {r:g}")
    if len(set(ratios)) != len(ratios):
        raise ValueError(f"--sweep cav_ratio: repeated values in {text!r}")
    return ratios


def run_sweep_command(args: argparse.Namespace) -> int:
    """``cavshield simulate --sweep ...``: run the grid of :mod:`cavshield.env.sweep`, print it, write JSON / CSV."""
    from tqdm import tqdm

    from cavshield.env.metrics import COMFORT_THRESHOLD
    from cavshield.env.sweep import SweepConfig, report, run_sweep, write_outputs
    from cavshield.env.vehicles.cooperative import CooperativeParams

    ratios = _parse_sweep(args.sweep)
    densities = _float_list("--density", "0.3,0.6,0.9" if args.density is None else args.density)
    for d in densities:
        if d <= 0:
            raise ValueError(f"--density must be > 0, got {d:g}")
    if len(set(densities)) != len(densities):
        raise ValueError(f"--density: repeated values in {args.density!r}")
    episodes = DEFAULT_SWEEP_EPISODES if args.episodes is None else args.episodes
    steps = DEFAULT_SWEEP_STEPS if args.steps is None else args.steps
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0 for a sweep, got {args.seed}")
    if args.unshielded:
        raise ValueError("--unshielded: a sweep always runs the proven shield (its audit is part of the result)")
    if args.hard_brake_rate:
        raise ValueError("--hard-brake-rate is not supported with --sweep")
    threshold = COMFORT_THRESHOLD if args.comfort_threshold is None else args.comfort_threshold
    if not (math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"--comfort-threshold must be > 0, got {threshold}")
    shield = shield_config_of(args)
    if not shield.bounds.is_zero:
        raise ValueError("--shield-config: a sweep runs on the exact state; its uncertainty bounds must be 0")
    config = SweepConfig(
        cav_ratios=ratios,
        densities=densities,
        controllers=("cooperative", "idm"),  # both always run side by side; the acceptance is about cooperative
        episodes=episodes,
        steps=steps,
        seed=args.seed,
        n_vehicles=args.n_vehicles,
        n_lanes=args.lanes,
        cav_lanes=args.cav_lanes or "mobil",
        comfort_threshold=threshold,
        shield=shield.shield,
        cooperative=CooperativeParams(shield=shield.shield),
    )
    with tqdm(
        total=steps * len(config.controllers), desc="sweep", unit="step", disable=args.no_progress, file=sys.stderr
    ) as bar:
        result = run_sweep(config, progress=bar.update)
    print(report(result))
    write_outputs(result, args.json, args.csv)
    for path in (args.json, args.csv):
        if path:
            print(f"written {path}")
    return 0


def run_simulate(args: argparse.Namespace, collect: list | None = None) -> int:
    """Handler of ``cavshield simulate``; returns the exit status (``collect``: append the metric rows)."""
    if args.sweep is not None:
        return run_sweep_command(args)
    if getattr(args, "compare_v2v", False):
        return run_compare_v2v(args)

    import numpy as np
    from tqdm import tqdm

    from cavshield.env.metrics import (
        COMFORT_THRESHOLD,
        REWARD_WEIGHT,
        EpisodeAccumulator,
        FirstKnowledge,
        own_sensor_knowledge,
        step_metrics,
    )
    from cavshield.env.scenarios import registry
    from cavshield.env.scenarios.obstacles import forced_merge
    from cavshield.env.sensing.v2v import V2VChannel, V2VConfig
    from cavshield.env.simulator import SimConfig, step
    from cavshield.env.sweep import mobil_proposals
    from cavshield.env.vehicles.cooperative import CooperativeParams, LeaderBroadcast
    from cavshield.env.vehicles.idm import IDMParams
    from cavshield.shield.actions import Behaviour

    if args.list_scenarios:
        print(registry.describe())
        return 0

    if args.csv:
        raise ValueError("--csv is only written by a sweep (--sweep)")
    if args.episodes is not None:
        raise ValueError("--episodes applies to --sweep only (one run uses --batch)")
    densities = _float_list("--density", "0.3" if args.density is None else args.density)
    if len(densities) != 1:
        raise ValueError(f"--density takes one value without --sweep, got {args.density!r}")
    args.density = densities[0]
    args.steps = DEFAULT_STEPS if args.steps is None else args.steps
    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    for option, value in (("--n-vehicles", args.n_vehicles), ("--lanes", args.lanes)):
        if value < 1:
            raise ValueError(f"{option} must be >= 1, got {value}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if not (math.isfinite(args.hard_brake_rate) and args.hard_brake_rate >= 0):
        raise ValueError(f"--hard-brake-rate must be a finite number >= 0, got {args.hard_brake_rate}")
    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1, got {args.batch}")
    if args.cav_ratio is not None and not 0.0 <= args.cav_ratio <= 1.0:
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
    cooperative = args.cav_controller == "cooperative"
    shield = shield_config_of(args)
    scenario = registry.get_scenario(args.scenario)
    try:
        freeway = registry.make_config(
            scenario.name,
            n_vehicles=args.n_vehicles,
            **({} if args.cav_ratio is None else {"cav_ratio": args.cav_ratio}),
            density=args.density,
            n_lanes=args.lanes,
            shield=shield.shield,
        )
        sim = SimConfig(
            n_lanes=args.lanes,
            hard_brake_rate=args.hard_brake_rate,
            cav_controller=CooperativeParams(shield=shield.shield) if cooperative else IDMParams(),
        )
    except ValueError as error:  # a cross-field check (density too high for N, hard-brake rate × dt > 1)
        raise ValueError(flag_message(str(error))) from None
    v2v = getattr(args, "v2v", None)
    visibility = None
    if v2v is not None:
        if not freeway.road.curves:
            raise ValueError(f"--v2v needs a road with curves (occlusion); scenario {args.scenario!r} has none")
        from cavshield.env.sensing.free_space import FreeSpaceConfig, KnownFreeRoad

        visibility = KnownFreeRoad(freeway.road, args.batch, freeway.n_cav, FreeSpaceConfig(share=v2v == "on"))
    hook, audit, label = _load_shield(args.unshielded, sim, shield, visibility)
    if visibility is not None and audit is None:
        raise ValueError("--v2v needs the shield (occlusion acts through it); drop --unshielded")
    rng = np.random.default_rng(args.seed)
    state = registry.initial_state(freeway, args.batch, rng)
    n_slots, n_cav = state.shape[1], freeway.n_cav
    has_obstacles = bool(state.is_obstacle.any())
    road = freeway.road if freeway.road.curves else None  # sensors' geometry on a curved loop
    lanes = args.cav_lanes or "keep"
    shielded = label != "UNSHIELDED"
    declared = shield.shield.brake_ego if shielded else None  # a CAV declares the b_ego its shield keeps
    channel = V2VChannel(V2VConfig(), args.batch, n_slots, declared_brake=declared) if cooperative or shielded else None
    accumulator = EpisodeAccumulator(args.batch, n_slots)
    sources = ("own", "shared") if visibility is not None else ("own",)
    knowledge = FirstKnowledge(args.batch, n_cav, n_slots, sources) if has_obstacles else None
    print(
        f"cavshield simulate: {args.scenario}, N={freeway.n_vehicles} ({n_cav} CAVs), "
        f"rho={freeway.density} veh/10 m, ring {freeway.road_length:.1f} m, {freeway.n_lanes} lanes, "
        f"batch {args.batch}, {args.steps} steps of {sim.dt} s, seed {args.seed}, CAV hook: {label}, "
        f"CAV controller: {args.cav_controller}, CAV lanes: {lanes}, shield config: {args.shield_config or 'paper'} "
        f"(b_ego {shield.shield.brake_ego:g}, b_other {shield.shield.brake_other:g} m/s^2, declared leader bounds "
        f"{'used' if shield.shield.use_declared_brake else 'not used'})"
    )
    print(f"geometry: {scenario.geometry(freeway)}")
    if label == "UNSHIELDED":
        print("WARNING: UNSHIELDED run - CAV actions are not checked by any shield (no safety claim).")
    from cavshield.env.neighbours import find_neighbours

    neighbours = find_neighbours(state, sim.n_lanes)
    planned = np.zeros(state.shape, dtype=np.int64)  # CAVs keep lane (KL = 0) or follow MOBIL ...
    outside_steps = 0  # CAV control steps spent outside the shield's invariant (all CAVs, all episodes)
    if video is not None:
        from cavshield.env.render import renderer_for

        renderer = renderer_for(freeway.road)
        video.append(renderer.render(state))
    started = time.perf_counter()
    # CAVs executing a verified lane-change plan broadcast it (cavshield.env.sensing.commitments): feed-forward
    commitments = None
    if channel is not None and shielded and shield.shield.lane_change_plans and hasattr(hook, "commitment_broadcast"):
        from cavshield.env.sensing.commitments import CommitmentRing

        commitments = CommitmentRing(channel)
    feed_forward_steps = 0  # CAV-steps whose leader's message carried a standing commitment
    if channel is not None:
        channel.step(state, neighbours, rng)
        if commitments is not None:
            commitments.record(*hook.commitment_broadcast(state))
    for k in tqdm(range(args.steps), desc="simulate", unit="step", disable=args.no_progress, file=sys.stderr):
        before = state
        if lanes == "mobil" and k % sim.decision_steps == 0:
            planned = mobil_proposals(state, neighbours, sim)
        proposed = planned
        if has_obstacles:  # ... and a CAV whose lane is blocked ahead proposes to leave it
            known = None if visibility is None else visibility.obstacle_ahead(state, neighbours)
            offset, _ = forced_merge(state, neighbours, n_cav, known=known)
            merge = np.where(offset < 0, int(Behaviour.CL), np.where(offset > 0, int(Behaviour.CR), 0))
            proposed = planned.copy()  # (the merge rule is re-evaluated every step, never remembered)
            proposed[:, :n_cav] = np.where(offset != 0, merge, planned[:, :n_cav])
            if visibility is None:
                knowledge.update(state, own_sensor_knowledge(state, neighbours, n_cav, road=road), "own")
            elif visibility.known is not None:  # what the CAV knows: own sight, and with --v2v on shared reports
                knowledge.update(state, visibility.own_known, "own")
                knowledge.update(state, visibility.known, "shared")
        broadcast = None
        if channel is not None:
            broadcast = LeaderBroadcast.from_channel(
                channel, sim.dt, commitments=commitments, control_period=sim.dt if commitments is not None else None
            )
        if commitments is not None and broadcast is not None and broadcast.committed_accel is not None:
            feed_forward_steps += int(np.count_nonzero(np.isfinite(broadcast.committed_accel[:, :n_cav])))
        state, info = step(state, proposed, sim, rng, hook, neighbours=neighbours, broadcast=broadcast)
        neighbours = info.neighbours_after
        if channel is not None:
            channel.step(state, neighbours, rng)
            if commitments is not None:
                commitments.record(*hook.commitment_broadcast(state))
        unsafe = None
        if audit is not None:
            checked = audit(before, info.neighbours, info.shield_output, broadcast)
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
            step_metrics(state, info, unsafe=unsafe, comfort_threshold=threshold, reward_weight=weight, dt=sim.dt),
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
        ("time lost vs free flow [s per vehicle]", summary["time_lost_per_vehicle"].mean()),
        ("jam, speed < 5 m/s [vehicle-s]", summary["jam"].mean()),
        ("shield interventions", int(summary["interventions"].sum())),
        ("unsafe actions executed" + ("" if audit else " (no audit: UNSHIELDED)"), int(summary["unsafe"].sum())),
        (
            f"CAV-steps outside the invariant ({summary['outside_invariant_start'].sum()} CAVs at the start)",
            int(summary["outside_invariant"].sum()),
        ),
    ]
    if knowledge is not None:
        known = knowledge.summary()
        rows += [
            ("obstacle first seen, own sensors [m upstream]", float(np.nanmean(known["first_known_own_m"]))),
            ("CAV-obstacle pairs seen, own sensors [fraction]", float(known["known_own"].mean())),
        ]
        if "first_known_shared_m" in known:
            rows += [
                ("obstacle first known, own + shared [m upstream]", float(np.nanmean(known["first_known_shared_m"]))),
                ("CAV-obstacle pairs known, own + shared [fraction]", float(known["known_shared"].mean())),
            ]
    if collect is not None:
        collect.append(dict(rows))
    if audit is not None:
        rows.append(("CAV steps outside the invariant", outside_steps))
    if commitments is not None:
        rows.append(("verified lane-change plans committed", int(hook.commitments)))
        rows.append(("CAV-steps with a leader's commitment as feed-forward", feed_forward_steps))
    width = max(len(name) for name, _ in rows)
    print(f"{'metric':<{width}}  value")
    for name, value in rows:
        shown = f"{value:.3f}" if isinstance(value, float) else str(value)
        print(f"{name:<{width}}  {shown}")
    print(f"simulated {args.batch * args.steps * n_slots / elapsed:,.0f} vehicle-steps/s ({elapsed:.2f} s wall)")
    if args.json:
        payload = {
            "scenario": args.scenario,
            "cav_ratio": freeway.cav_ratio,
            "density": args.density,
            "n_vehicles": freeway.n_vehicles,
            "n_cav": freeway.n_cav,
            "lanes": freeway.n_lanes,
            "steps": args.steps,
            "dt": sim.dt,
            "seed": args.seed,
            "batch": args.batch,
            "hook": label,
            "v2v": v2v,
            "cav_controller": args.cav_controller,
            "cav_lanes": lanes,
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


#: Metric rows of the --compare-v2v table: (label, row name in run_simulate's table).
_COMPARE_ROWS = (
    ("v [m/s]", "average velocity [m/s]"),
    ("jam [veh-s]", "jam, speed < 5 m/s [vehicle-s]"),
    ("time lost [s/veh]", "time lost vs free flow [s per vehicle]"),
    ("first known, own [m]", "obstacle first seen, own sensors [m upstream]"),
    ("first known, own+shared [m]", "obstacle first known, own + shared [m upstream]"),
    ("ES steps", "CAV emergency stops (step count)"),
    ("unsafe actions", "unsafe actions executed"),
    ("CAV-at-fault collision episodes", "episodes with CAV-at-fault collision"),
)


def run_compare_v2v(args: argparse.Namespace) -> int:
    """``simulate --compare-v2v``: --v2v off vs on (same seeds) for keep-lane and MOBIL CAVs, side by side,
    then the acceptance lines of issue 16 (first knowledge >= 2x farther, v >= +10 %, jam >= -30 %, 0 unsafe
    and 0 CAV-at-fault collisions) for each policy. Exit status 0 also when a criterion is not met (the
    lines say so)."""
    import copy

    results = {}
    for lanes in ("keep", "mobil"):
        for v2v in ("off", "on"):
            run = copy.copy(args)
            run.compare_v2v, run.v2v, run.cav_lanes, run.json = False, v2v, lanes, None
            collected: list = []
            print(f"--- CAV lanes {lanes}, --v2v {v2v} ---")
            run_simulate(run, collect=collected)
            results[lanes, v2v] = collected[0]
    header = f"{'metric':<32}" + "".join(
        f"{f'{lanes} {v2v}':>14}" for lanes in ("keep", "mobil") for v2v in ("off", "on")
    )
    print("\n" + header)
    for label, key in _COMPARE_ROWS:
        cells = []
        for lanes in ("keep", "mobil"):
            for v2v in ("off", "on"):
                value = results[lanes, v2v].get(key, float("nan"))
                cells.append(f"{value:>14.3f}" if isinstance(value, float) else f"{value:>14}")
        print(f"{label:<32}" + "".join(cells))
    for lanes in ("keep", "mobil"):
        off, on = results[lanes, "off"], results[lanes, "on"]
        first_off = off["obstacle first seen, own sensors [m upstream]"]
        first_on = on["obstacle first known, own + shared [m upstream]"]
        v_gain = on["average velocity [m/s]"] / off["average velocity [m/s]"] - 1
        jam_off, jam_on = off["jam, speed < 5 m/s [vehicle-s]"], on["jam, speed < 5 m/s [vehicle-s]"]
        jam_cut = 1 - jam_on / jam_off if jam_off > 0 else float("nan")
        safe = all(
            r["unsafe actions executed"] == 0 and r["episodes with CAV-at-fault collision"] == 0 for r in (off, on)
        )
        checks = (
            (
                f"first knowledge {first_on:.1f} m vs {first_off:.1f} m = {first_on / first_off:.2f}x >= 2x",
                first_on >= 2 * first_off,
            ),
            (f"average velocity +{100 * v_gain:.1f} % >= +10 %", v_gain >= 0.10),
            (f"jam -{100 * jam_cut:.1f} % >= 30 % lower", jam_cut >= 0.30),
            ("0 unsafe actions, 0 CAV-at-fault collisions (on and off)", safe),
        )
        for text, ok in checks:
            print(f"ACCEPTANCE [{lanes}] {text}: {'MET' if ok else 'NOT MET'}")
    return 0
