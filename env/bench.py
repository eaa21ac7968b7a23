"""Benchmark: vehicle-steps per second of our simulator vs highway-env, and peak memory.

``python -m cavshield.env.bench [--json PATH] [--quick]`` measures, in the same run:

1. highway-env ``highway-v0`` with 30 vehicles (29 IDM/MOBIL + the controlled one), 3 lanes,
   ``simulation_frequency = policy_frequency = 10`` Hz (one env step = one 0.1 s simulation step, as
   ours), its observation reduced as far as its config allows (``Kinematics`` of 1 vehicle with the one
   feature ``presence``), no rendering; episodes that end are reset outside the timed window;
2. our core step (IDM + MOBIL + CAV car following through the ``Unshielded`` hook + collisions) at
   batch 1, 256 and 1024, 30 vehicles, 3 lanes;
3. our full model: core + sensors + V2V (``cavshield.env.agents.sensing_v2v.SensingAndV2V``, env-comm's layer, when installed)
   at batch 256, sensing and broadcasting every control step (the target's configuration) and, for
   information, once per decision (``V2VConfig.period_steps = 10``); and the full model with the
   shield (``cavshield.env.safety.proven_shield.ShieldedHook`` + ground-truth audit) when installed;
4. peak traced memory (``tracemalloc``: numpy registers its buffers) of the full model stepping at
   batch 1024 x 30;
5. the core step on the other scenarios (:mod:`cavshield.env.scenarios.registry`: ``lane-drop``,
   ``trucks``, ``obstacle-corner``) at batch 256, beside freeway's: 30 moving vehicles each (the
   obstacle slots are not counted as vehicle-steps), with the ratio to freeway's core step.
6. where the shielded step's time goes (:func:`shield_breakdown`): the hook's glue (role table and boxes),
   scene-level Φ, the whole hook, and the ground-truth audit at batch 256, on the numpy reference and on
   the compiled path (:mod:`cavshield.shield.compiled`, :mod:`cavshield.env.safety.kernels`), beside the
   unshielded full step measured in the same run.
7. V2V authentication (:mod:`cavshield.env.sensing.authentication`): Ed25519 sign / verify / certificate
   check per message, and the authenticated channel step against the plain one in the same run.

``--scaling`` prints only the scaling curves (:func:`scaling`): the cost per vehicle-step of the core step and
of the shielded step over batch 1 ... 4096 (30 vehicles) and over N = 30 ... 300 vehicles on a proportionally
longer ring (same density, batch 64), where each curve stops being flat, and the N = 300 / N = 30 ratio.

Figures are medians over ``--repeats`` timed windows (wall clock, ``time.perf_counter``); CPU time
(``time.process_time``) is printed too because the benchmark machine may be shared. A vehicle-step is
one vehicle advanced by one 0.1 s step. Ratios are against highway-env measured in this run.
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from collections.abc import Callable

import numpy as np

#: Vehicles in every configuration (issue 2: highway-v0 with 30 vehicles). []
N_VEHICLES = 30
#: Lanes in every configuration. []
N_LANES = 3


def _timed(fn: Callable[[], None], steps: int, repeats: int) -> tuple[float, float]:
    """Median (wall, cpu) seconds per call of ``fn`` over ``repeats`` windows of ``steps`` calls."""
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(steps):
            fn()
        walls.append((time.perf_counter() - wall) / steps)
        cpus.append((time.process_time() - cpu) / steps)
    return float(np.median(walls)), float(np.median(cpus))


def bench_highway_env(steps: int, repeats: int, seed: int = 0) -> dict:
    """highway-v0 at 10 Hz with 30 vehicles; returns seconds per simulation step (wall, cpu)."""
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the environments)

    config = {
        "lanes_count": N_LANES,
        "vehicles_count": N_VEHICLES - 1,  # + the controlled vehicle = 30
        "controlled_vehicles": 1,
        "simulation_frequency": 10,
        "policy_frequency": 10,
        "duration": 10_000,
        "observation": {"type": "Kinematics", "vehicles_count": 1, "features": ["presence"]},
        "action": {"type": "DiscreteMetaAction"},
        "offscreen_rendering": True,
        "render_agent": False,
    }
    env = gym.make("highway-v0", config=config, render_mode=None)
    env.reset(seed=seed)
    idle = env.unwrapped.action_type.actions_indexes["IDLE"]
    pending_reset = [False]

    def one_step():
        if pending_reset[0]:
            return
        _, _, terminated, truncated, _ = env.step(idle)
        pending_reset[0] = terminated or truncated

    walls, cpus = [], []
    for _ in range(repeats):
        env.reset(seed=seed)
        pending_reset[0] = False
        done_steps = 0
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(steps):
            if pending_reset[0]:
                break
            one_step()
            done_steps += 1
        walls.append((time.perf_counter() - wall) / max(done_steps, 1))
        cpus.append((time.process_time() - cpu) / max(done_steps, 1))
    n_vehicles = len(env.unwrapped.road.vehicles)
    env.close()
    wall, cpu = float(np.median(walls)), float(np.median(cpus))
    return {
        "seconds_per_step": wall,
        "cpu_seconds_per_step": cpu,
        "vehicles": n_vehicles,
        "vehicle_steps_per_s": n_vehicles / wall,
        "cpu_vehicle_steps_per_s": n_vehicles / cpu,
    }


def _make(batch: int, seed: int, scenario: str = "freeway", n_vehicles: int = N_VEHICLES):
    from cavshield.env.neighbours import find_neighbours
    from cavshield.env.scenarios import registry
    from cavshield.env.simulator import SimConfig

    freeway = registry.make_config(scenario, n_vehicles=n_vehicles, n_lanes=N_LANES)
    sim = SimConfig(n_lanes=N_LANES)
    rng = np.random.default_rng(seed)
    state = registry.initial_state(freeway, batch, rng)
    return freeway, sim, rng, state, find_neighbours(state, N_LANES)


def _full_model_loop(
    batch: int,
    seed: int,
    with_layer: bool,
    shielded: bool,
    v2v_period: int = 1,
    scenario: str = "freeway",
    n_vehicles: int = N_VEHICLES,
):
    """A closure doing one full control step, and a label of the parts included."""
    from cavshield.env.safety.hook import Unshielded
    from cavshield.env.simulator import step

    freeway, sim, rng, state, neighbours = _make(batch, seed, scenario, n_vehicles)
    parts = ["IDM", "MOBIL", "CAV car following", "collisions"]
    hook, audit = Unshielded(), None
    if shielded:
        from cavshield.env.safety.audit import audit_executed_actions
        from cavshield.env.safety.proven_shield import ShieldedHook
        from cavshield.shield.params import ShieldParams

        params = ShieldParams()
        hook = ShieldedHook(params, sim_config=sim)
        audit = lambda s, nb, out: audit_executed_actions(s, nb, out, params)  # noqa: E731
        parts.append("shield + audit")
    layer = None
    if with_layer:
        from cavshield.env.agents.sensing_v2v import SensingAndV2V
        from cavshield.env.sensing.observation_layout import ObservationConfig

        layer = SensingAndV2V(
            ObservationConfig(), batch, freeway.n_cav, sim.n_lanes, sim.lane_change_duration, sim.lane_width
        )
        layer.reset()
        parts += [
            "sensors",
            "V2V" + (f" every {v2v_period} steps" if v2v_period > 1 else ""),
            "observation every decision",
        ]
    proposed = np.zeros(state.shape, dtype=np.int64)
    box = {"state": state, "nb": neighbours, "k": 0}

    def one_step():
        before = box["state"]
        new, info = step(before, proposed, sim, rng, hook, neighbours=box["nb"])
        if audit is not None:
            audit(before, info.neighbours, info.shield_output)
        if layer is not None:
            if box["k"] % v2v_period == 0:
                layer.step(new, info.neighbours_after, rng)
            box["k"] += 1
            if box["k"] % sim.decision_steps == 0:
                layer.observe(new)
        box["state"], box["nb"] = new, info.neighbours_after

    return one_step, parts


def bench_ours(
    batch: int,
    steps: int,
    repeats: int,
    with_layer=False,
    shielded=False,
    seed: int = 0,
    v2v_period: int = 1,
    scenario: str = "freeway",
) -> dict:
    """Our step at ``batch`` x 30 vehicles of ``scenario``; returns timings and the parts included."""
    one_step, parts = _full_model_loop(batch, seed, with_layer, shielded, v2v_period, scenario)
    for _ in range(3):  # warm-up
        one_step()
    wall, cpu = _timed(one_step, steps, repeats)
    return {
        "batch": batch,
        "scenario": scenario,
        "parts": parts,
        "seconds_per_step": wall,
        "cpu_seconds_per_step": cpu,
        "vehicle_steps_per_s": batch * N_VEHICLES / wall,
        "cpu_vehicle_steps_per_s": batch * N_VEHICLES / cpu,
    }


def peak_memory(batch: int, steps: int, with_layer: bool, seed: int = 0) -> dict:
    """Peak traced memory [MiB] while building and stepping the model at ``batch`` x 30."""
    tracemalloc.start()
    try:
        one_step, parts = _full_model_loop(batch, seed, with_layer, shielded=False)
        for _ in range(steps):
            one_step()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return {"batch": batch, "parts": parts, "peak_mib": peak / 2**20}


def shield_breakdown(batch: int, repeats: int, seed: int = 0) -> dict:
    """Median milliseconds of each part of the shielded step at ``batch`` x 30, per backend (numpy, numba).

    Parts, all on the same freeway state and its neighbour table, as the hook runs them (over the leading CAV
    slots, :func:`cavshield.env.safety.shield_inputs.cav_slots`): ``glue`` (:func:`build_inputs`: role table,
    boxes), ``phi`` (:func:`cavshield.shield.priority.map_scene` on those inputs), ``hook`` (the whole
    :class:`ShieldedHook` call), ``audit`` (:func:`audit_executed_actions` of the hook's output). Proposals are
    KL, as in the full-model loop, so the lane-change MPC (about 1 ms per verified change) is not in the table.
    """
    from cavshield.env.safety import kernels
    from cavshield.env.safety.audit import audit_executed_actions
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.safety.shield_inputs import build_inputs, cav_slots
    from cavshield.shield import compiled
    from cavshield.shield.params import ShieldParams
    from cavshield.shield.priority import map_scene

    _, sim, rng, state, nb = _make(batch, seed)
    params = ShieldParams()
    proposed = np.zeros(state.shape, dtype=np.int64)  # KL, as in the full-model loop (no MPC verifications)
    desired = rng.uniform(-2.0, 2.0, state.shape)
    c = cav_slots(state)
    cav = (state.is_cav & state.valid)[:, :c]
    out: dict = {}
    backends = ["numpy"] + (
        ["numba"] if compiled.default_backend() == "numba" and kernels.DEFAULT_BACKEND == "numba" else []
    )
    saved_default, saved_kernel = compiled.default_backend, kernels._role_table_nb
    try:
        for backend in backends:
            compiled.default_backend = lambda b=backend: b  # the default of map_actions / map_scene
            kernels._role_table_nb = saved_kernel if backend == "numba" else None  # the default of the env glue
            hook = ShieldedHook(params, sim_config=sim)
            inputs = build_inputs(state, nb, proposed, desired, params, slots=c)
            output = hook(state, nb, proposed, desired)
            parts = {
                "glue": lambda: build_inputs(state, nb, proposed, desired, params, slots=c),
                "phi": lambda inputs=inputs, hook=hook: map_scene(
                    inputs, state.s[:, :c], state.length[:, :c], state.road_length, params, participates=cav,
                    check=False,
                    lane_change_verifier=hook.lane_change_verifier,
                ),
                "hook": lambda hook=hook: hook(state, nb, proposed, desired),
                "audit": lambda output=output: audit_executed_actions(state, nb, output, params),
            }  # fmt: skip
            out[backend] = {}
            for name, fn in parts.items():
                fn()
                out[backend][name] = 1e3 * _timed(fn, 10, repeats)[0]
    finally:
        compiled.default_backend, kernels._role_table_nb = saved_default, saved_kernel
    return out


#: Batch sizes of the ``--scaling`` batch sweep (30 vehicles). []
SCALING_BATCHES = (1, 4, 16, 64, 256, 1024, 4096)
#: Vehicle counts of the ``--scaling`` ring sweep (same density: the ring grows with N). []
SCALING_VEHICLES = (30, 60, 120, 300)
#: Batch of the ring sweep. []
SCALING_RING_BATCH = 64
#: A point is "flat" while its cost per vehicle-step is within this factor of the sweep's best. []
FLAT_FACTOR = 1.5


def _cost_per_vehicle_step(batch: int, n_vehicles: int, shielded: bool, repeats: int, seed: int = 0) -> dict:
    """Nanoseconds per vehicle-step (wall, CPU) of the core step (or core + shield + audit) at ``batch`` x N."""
    one_step, parts = _full_model_loop(batch, seed, False, shielded, n_vehicles=n_vehicles)
    for _ in range(2):  # warm-up (compilation, caches)
        one_step()
    vehicle_steps = batch * n_vehicles
    steps = int(min(200, max(3, 2_000_000 // (vehicle_steps * (3 if shielded else 1)))))
    wall, cpu = _timed(one_step, steps, repeats)
    return {
        "batch": batch,
        "vehicles": n_vehicles,
        "parts": parts,
        "ns_per_vehicle_step": 1e9 * wall / vehicle_steps,
        "cpu_ns_per_vehicle_step": 1e9 * cpu / vehicle_steps,
    }


def _flat_until(points: list[dict], key: str) -> tuple[int, int]:
    """``(first, last)`` indices of the flat stretch of a sweep: the points within :data:`FLAT_FACTOR` of the
    best CPU cost per vehicle-step, grown from the best point in both directions while they stay within."""
    cost = np.array([p["cpu_ns_per_vehicle_step"] for p in points])
    best = int(np.argmin(cost))
    lo = hi = best
    while lo > 0 and cost[lo - 1] <= FLAT_FACTOR * cost[best]:
        lo -= 1
    while hi < len(cost) - 1 and cost[hi + 1] <= FLAT_FACTOR * cost[best]:
        hi += 1
    return lo, hi


def scaling(repeats: int = 3) -> dict:
    """Cost per vehicle-step of the core step and of the shielded step (core + shield + audit) over the batch
    (:data:`SCALING_BATCHES`, 30 vehicles) and over the ring (:data:`SCALING_VEHICLES` at batch
    :data:`SCALING_RING_BATCH`, density fixed so that the ring's length grows with N); prints both tables, the
    flat stretch of each sweep and the N = 300 / N = 30 ratio (target <= 2)."""
    have_shield = _module_available("cavshield.env.safety.proven_shield")
    models = [False, True] if have_shield else [False]
    out: dict = {"batch_sweep": {}, "ring_sweep": {}, "flat_factor": FLAT_FACTOR}
    print(f"cavshield.env.bench --scaling: {N_LANES} lanes, 10 Hz; ns per vehicle-step, medians of {repeats} windows")
    for shielded in models:
        name = "shielded" if shielded else "core"
        batch_points = [_cost_per_vehicle_step(b, N_VEHICLES, shielded, repeats) for b in SCALING_BATCHES]
        ring_points = [_cost_per_vehicle_step(SCALING_RING_BATCH, n, shielded, repeats) for n in SCALING_VEHICLES]
        out["batch_sweep"][name], out["ring_sweep"][name] = batch_points, ring_points
        print(f"  {name} step [{', '.join(batch_points[0]['parts'])}]")
        for label, points, key in (
            (f"batch sweep ({N_VEHICLES} vehicles)", batch_points, "batch"),
            (f"ring sweep (batch {SCALING_RING_BATCH}, same density)", ring_points, "vehicles"),
        ):
            print(f"    {label}:")
            print(f"      {key:>8} {'ns/veh-step':>12} {'CPU ns':>10}")
            for pt in points:
                print(f"      {pt[key]:>8} {pt['ns_per_vehicle_step']:12.1f} {pt['cpu_ns_per_vehicle_step']:10.1f}")
            lo, hi = _flat_until(points, key)
            out[f"{name}_{key}_flat"] = [points[lo][key], points[hi][key]]
            print(
                f"      flat (within {FLAT_FACTOR}x of the best CPU cost) from {key} {points[lo][key]} "
                f"to {points[hi][key]}"
            )
        fixed_us = 1e-3 * batch_points[0]["cpu_ns_per_vehicle_step"] * N_VEHICLES
        out[f"{name}_fixed_cost_per_step_us"] = fixed_us
        print(
            f"    why: one step at batch 1 costs {fixed_us:.0f} us of CPU, almost all of it fixed per step (Python"
            f" and numpy call overhead of the ~dozens of array operations), so the cost per vehicle-step falls as"
            f" 1/B until the arrays are large enough for that overhead to vanish (from batch"
            f" {out[f'{name}_batch_flat'][0]} on)"
        )
        growth = ring_points[-1]["cpu_ns_per_vehicle_step"] / ring_points[0]["cpu_ns_per_vehicle_step"]
        out[f"{name}_n300_over_n30"] = growth
        print(
            f"    N = {SCALING_VEHICLES[-1]} / N = {SCALING_VEHICLES[0]} cost per vehicle-step (CPU): {growth:.2f}x "
            f"(target <= 2x: {'met' if growth <= 2 else 'NOT met'})"
        )
    print(
        "  why the ring sweep stays flat: no part does per-pair work (neighbours: one argsort per lane, O(N log N);"
        " collisions walk each vehicle's leader chain while it is within a footprint; Φ and the audit run per"
        " vehicle), and a longer ring at the same density keeps every vehicle's neighbourhood the same size; the"
        " larger arrays also amortise the fixed per-step cost, so the cost per vehicle-step falls a little with N"
    )
    return out


def _module_available(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None


def run(quick: bool = False, repeats: int = 5) -> dict:
    """All measurements; returns the JSON-ready results (and prints them)."""
    steps_hw = 30 if quick else 100
    steps_ours = 10 if quick else 40
    have_layer = _module_available("cavshield.env.agents.batched")
    have_shield = _module_available("cavshield.env.safety.proven_shield")
    print(
        f"cavshield.env.bench: {N_VEHICLES} vehicles, {N_LANES} lanes, 10 Hz; medians of {repeats} windows "
        f"(wall clock; CPU time in brackets)"
    )
    results: dict = {"vehicles": N_VEHICLES, "lanes": N_LANES, "repeats": repeats}
    hw = bench_highway_env(steps_hw, repeats)
    results["highway_env"] = hw
    print(
        f"  highway-env highway-v0 ({hw['vehicles']} vehicles): {hw['vehicle_steps_per_s']:>12,.0f} vehicle-steps/s "
        f"[{hw['cpu_vehicle_steps_per_s']:,.0f}]"
    )
    results["ours"] = []
    configs = [(1, False, False, 1), (256, False, False, 1), (1024, False, False, 1)]
    if have_layer:
        configs += [(256, True, False, 1), (256, True, False, 10)]
    if have_layer and have_shield:
        configs.append((256, True, True, 1))
    for batch, layer, shielded, period in configs:
        steps = max(10, steps_ours * (4 if batch == 1 else 1) // (4 if batch >= 1024 else 1))
        r = bench_ours(batch, steps, repeats, with_layer=layer, shielded=shielded, v2v_period=period)
        r["ratio_vs_highway_env"] = r["vehicle_steps_per_s"] / hw["vehicle_steps_per_s"]
        r["cpu_ratio_vs_highway_env"] = r["cpu_vehicle_steps_per_s"] / hw["cpu_vehicle_steps_per_s"]
        results["ours"].append(r)
        print(
            f"  ours batch {batch:>4} [{', '.join(r['parts'])}]:\n"
            f"      {r['vehicle_steps_per_s']:>12,.0f} vehicle-steps/s [{r['cpu_vehicle_steps_per_s']:,.0f}]  "
            f"ratio {r['ratio_vs_highway_env']:,.0f}x [{r['cpu_ratio_vs_highway_env']:,.0f}x]"
        )
    core = results["ours"][1]
    results["scenarios"] = []
    for scenario in ("lane-drop", "trucks", "obstacle-corner"):
        r = bench_ours(256, steps_ours, repeats, scenario=scenario)
        r["ratio_vs_freeway"] = r["vehicle_steps_per_s"] / core["vehicle_steps_per_s"]
        r["cpu_ratio_vs_freeway"] = r["cpu_vehicle_steps_per_s"] / core["cpu_vehicle_steps_per_s"]
        r["ratio_vs_highway_env"] = r["vehicle_steps_per_s"] / hw["vehicle_steps_per_s"]
        results["scenarios"].append(r)
        print(
            f"  ours batch  256 {scenario} [{', '.join(r['parts'])}]:\n"
            f"      {r['vehicle_steps_per_s']:>12,.0f} vehicle-steps/s [{r['cpu_vehicle_steps_per_s']:,.0f}]  "
            f"{r['ratio_vs_freeway']:.2f}x freeway's core [{r['cpu_ratio_vs_freeway']:.2f}x], "
            f"{r['ratio_vs_highway_env']:,.0f}x highway-env"
        )
    if have_layer and have_shield:
        shielded = [r for r in results["ours"] if "shield + audit" in r["parts"]][0]
        unshielded = [r for r in results["ours"] if r["batch"] == 256 and "V2V" in r["parts"]][0]
        results["shield_cost"] = {
            "shielded_vehicle_steps_per_s": shielded["vehicle_steps_per_s"],
            "unshielded_vehicle_steps_per_s": unshielded["vehicle_steps_per_s"],
            "shielded_over_unshielded_time": unshielded["vehicle_steps_per_s"] / shielded["vehicle_steps_per_s"],
        }
        sc = results["shield_cost"]
        print(
            f"  shielded full model at batch 256: {sc['shielded_vehicle_steps_per_s']:,.0f} vehicle-steps/s, "
            f"{sc['shielded_over_unshielded_time']:.2f}x the unshielded step's time "
            f"({sc['unshielded_vehicle_steps_per_s']:,.0f}/s; target <= 2x: shield + audit <= the step itself)"
        )
        breakdown = shield_breakdown(256, repeats)
        results["shield_breakdown_ms"] = breakdown
        unshielded_ms = 1e3 * 256 * N_VEHICLES / unshielded["vehicle_steps_per_s"]
        print(f"  where the shielded step's time goes, batch 256 x {N_VEHICLES} (ms per step, medians):")
        print("    part                                   " + "".join(f"{b:>10}" for b in breakdown))
        labels = {
            "glue": "hook glue (role table, boxes)",
            "phi": "scene-level Φ (map_scene)",
            "hook": "whole ShieldedHook call",
            "audit": "ground-truth audit",
        }
        for key, label in labels.items():
            print(f"    {label:<38} " + "".join(f"{breakdown[b][key]:10.3f}" for b in breakdown))
        print(f"    {'unshielded full step (same run)':<38} {unshielded_ms:10.3f}")
    mem = peak_memory(1024, 3 if quick else 10, with_layer=have_layer)
    results["peak_memory"] = mem
    print(f"  peak traced memory, batch 1024 x {N_VEHICLES} [{', '.join(mem['parts'])}]: {mem['peak_mib']:.1f} MiB")
    full = [
        r for r in results["ours"] if r["batch"] >= 256 and "V2V" in r["parts"] and "shield + audit" not in r["parts"]
    ]  # sensing + V2V every control step
    best = full[0] if full else results["ours"][1]
    core = results["ours"][1]
    results["targets"] = {
        "ratio_1000x_wall": best["ratio_vs_highway_env"] >= 1000,
        "ratio_1000x_cpu": best["cpu_ratio_vs_highway_env"] >= 1000,
        "full_model_1M_vehicle_steps_per_s_wall": best["vehicle_steps_per_s"] >= 1e6,
        "full_model_1M_vehicle_steps_per_s_cpu": best["cpu_vehicle_steps_per_s"] >= 1e6,
        "peak_memory_below_1GiB": mem["peak_mib"] < 1024,
    }

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    tg = results["targets"]
    print(f"  targets, model [{', '.join(best['parts'])}] at batch {best['batch']} (wall clock / CPU time):")
    print(
        f"    >= 1000x highway-env: {verdict(tg['ratio_1000x_wall'])} ({best['ratio_vs_highway_env']:,.0f}x) / "
        f"{verdict(tg['ratio_1000x_cpu'])} ({best['cpu_ratio_vs_highway_env']:,.0f}x); "
        f"core alone {core['ratio_vs_highway_env']:,.0f}x / {core['cpu_ratio_vs_highway_env']:,.0f}x"
    )
    print(
        f"    >= 1e6 vehicle-steps/s: {verdict(tg['full_model_1M_vehicle_steps_per_s_wall'])} "
        f"({best['vehicle_steps_per_s']:,.0f}) / {verdict(tg['full_model_1M_vehicle_steps_per_s_cpu'])} "
        f"({best['cpu_vehicle_steps_per_s']:,.0f})"
    )
    print(f"    peak memory < 1 GiB: {verdict(tg['peak_memory_below_1GiB'])} ({mem['peak_mib']:.1f} MiB)")
    if _module_available("cryptography"):  # V2V authentication (cavshield.env.sensing.authentication)
        from cavshield.env.sensing.authentication import channel_cost, crypto_cost

        auth = {**crypto_cost(50 if quick else 500), **channel_cost(16 if quick else 64, 5 if quick else 20)}
        results["v2v_authentication"] = auth
        print(
            f"  V2V Ed25519 per message (CPU): sign {auth['sign_us']:.1f} us, verify {auth['verify_us']:.1f} us, "
            f"certificate {auth['certificate_us']:.1f} us; channel step with authentication "
            f"{auth['ratio']:.1f}x the plain one ({auth['messages_per_step']:.0f} messages/step)"
        )
    from cavshield.env.neighbours import DEFAULT_BACKEND

    results["kernels"] = DEFAULT_BACKEND
    print(
        f"  kernels: {DEFAULT_BACKEND} (neighbours, IDM, MOBIL, collisions, integration; "
        f"CAVSHIELD_NO_NUMBA=1 for the numpy reference path)"
    )
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cavshield.env.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    parser.add_argument("--quick", action="store_true", help="short windows (smoke test)")
    parser.add_argument("--repeats", type=int, default=5, help="timed windows per configuration (median)")
    parser.add_argument(
        "--scaling", action="store_true", help="only the scaling curves (batch 1..4096; N = 30..300 at fixed density)"
    )
    args = parser.parse_args(argv)
    from cavshield.shield.files import require_output_folder

    require_output_folder(parser, args.json, "--json")  # a missing folder fails now, not after the measurement
    if args.repeats < 1:
        print("error: --repeats must be >= 1", file=sys.stderr)
        return 2
    results = scaling(repeats=min(args.repeats, 3)) if args.scaling else run(quick=args.quick, repeats=args.repeats)
    if args.json:
        from cavshield.shield.files import write_json_atomic

        write_json_atomic(args.json, results)
        print(f"results written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
