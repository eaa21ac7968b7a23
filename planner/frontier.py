"""Lane-change headroom: the velocity–comfort frontier of rule-based lane policies on one scenario.

    python -m cavshield.planner.frontier [--scenario NAME] [--v2v on|off] [--episodes 32] [--steps 60]
                               [--num-envs 8] [--density 0.3] [--cav-ratio 0.6] [--seed 12345] [--policy RUN_DIR ...]
                               [--quick | --no-grid | --merge-only [--headroom-only]] [--merge-rules R,..]
                               [--merge-horizons M,..] [--merge-reach R,..] [--json PATH]

The acceptance test of the planner asks a learned policy for a higher average velocity than both
IDM + gap acceptance and IDM + MOBIL at equal or better comfort. How much room that leaves depends on the
scenario: where lane changes buy little speed, the two baselines, keep-lane and every sensible policy lie
within a few hundredths of a m/s. This benchmark measures that room instead of guessing it. It evaluates,
on the same scenarios (``cavshield.planner.evaluate``, same seed, shielded, ground-truth rule inputs):

* the reference policies ``keep-lane``, ``idm-gap`` and ``idm-mobil`` (their default parameters);
* a grid of re-tuned rule policies: gap acceptance with other speed-gain thresholds and look-ahead
  distances, and MOBIL with politeness p > 0 (it then weighs the followers' gains, i.e. it also moves
  out of a faster vehicle's way) and other acceleration thresholds Δa_th;
* time-aware variants of MOBIL and gap acceptance that keep their lane in the last sixth of the episode
  (:class:`cavshield.planner.baselines.QuietEnding`): a lane change near the end pays its comfort cost in full and
  has little time left to gain speed, so a policy that knows the time left (a learned one trained with
  ``--time-feature``) can do better on a T-step objective — these variants give the rule policies the same
  knowledge, so that a learned policy's win is not only its clock;
* MOBIL on the CAV's own observation (``obs-mobil``, :class:`cavshield.planner.baselines.ObservedMobilPolicy`, the
  learner's ``mobil`` prior), plain and time-aware, and time-aware with the stricter threshold Δa_th 0.9 m/s²;
* the time-weighted speed-gain rule on the CAV's own observation (:class:`cavshield.planner.baselines.SpeedGainPolicy`,
  :mod:`cavshield.planner.speed_gain`): at the learner's default prior threshold θ = 120 m always (also with
  ``--no-grid``, so that a trained policy is seen beside the rule it starts from), and in the grid at other θ;
* optionally trained checkpoints (``--policy``).

It prints every policy's average velocity v̄ [m/s], comfort c̄ and CAV lane changes, marks the
velocity–comfort Pareto frontier, and the *acceptance region* v̄ > max(v̄_gap, v̄_MOBIL) and
c̄ ≥ max(c̄_gap, c̄_MOBIL). The headline is the best velocity found at or above the required comfort,
as a margin over the required velocity (positive: some policy lies in the region).

The policies differ by hundredths of a m/s while the scenarios' own spread is tenths, so every point also
gets its *paired* difference to the reference that sets the required velocity and to the one that sets
the required comfort, as a mean over the episodes ± its standard error (all policies run the same
scenarios; :func:`paired_difference`). A margin within about two standard errors is not a result.
``--no-grid`` skips the rule grid: keep-lane, the references, the learner's prior rule and the ``--policy``
checkpoints, which is the acceptance check of the README.

**Other scenarios** (``--scenario NAME``, any name of :mod:`cavshield.env.scenarios.registry`; default the
freeway, whose figures are unchanged). A scenario with stationary obstacles (a stalled car, a lane closure)
is measured in the set-up of the obstacle cells of the learning criteria
(:func:`cavshield.reproduce.grids.learning_artefact`): every vehicle a CAV (:data:`OBSTACLE_SETUP`), V2V on with
shared vision (so occlusion hides what neither the own sensors nor the received reports show), 16 envs;
``--cav-ratio``, ``--num-envs`` and ``--v2v`` override it. The baselines are wrapped, as in
``cavshield evaluate``, in :class:`cavshield.planner.baselines.ForcedMerge`, which leaves a blocked lane as
soon as the CAV knows of the obstacle (within ``MERGE_HORIZON`` = 300 m). On such a scenario the grid adds the
*merge variants* (:func:`merge_grid`), upper bounds on what the knowledge of the obstacles is still worth
beyond what the rules extract from it: speed-gain, MOBIL and gap acceptance with the forced merge given

* (a) the knowledge the environment gives (own sight and received reports: ``sensed``), with other merge
  horizons than 300 m;
* (b) every obstacle, hidden or not (``omniscient``), at each horizon;
* (c) speed-gain with no forced merge at all (what the merge rule itself is worth);

and (a) and (b) also with the merge applied to every CAV with the obstacle within the horizon in its lane,
not only to the obstacle's immediate follower (reach ``lane``, "whole lane"). Every point then also gets its
paired velocity difference to speed-gain (``dv_prior_mps``, ``dv_prior_se``), and the headline is the best
merge variant's margin over speed-gain ± SE: how much better lane choice around the obstacles, with at most
the knowledge of the omniscient rule, does than the best rule, i.e. the room the obstacle information leaves
a learner that changes nothing else (gaps and timing are the rules' in every variant). ``--merge-only``
runs keep-lane, the references, the prior and the merge variants without the rule grid; ``--headroom-only``
(with it) only the prior and the merge variants, speed-gain then being the reference of both columns;
``--merge-rules``, ``--merge-horizons`` and ``--merge-reach`` narrow or widen the merge variants.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Callable, Sequence
from typing import Any

from cavshield.planner.merge_variants import (
    FREEWAY_SETUP,
    MERGE_HORIZONS,
    MERGE_REACHES,
    MERGE_RULES,
    OBSTACLE_SETUP,
    has_obstacles,
    merge_grid,
)
from cavshield.planner.speed_gain import DEFAULT_THRESHOLD

#: Reference policies that define the acceptance region.
REFERENCES = ("idm-gap", "idm-mobil")
#: Name of the learner's default prior rule (``--policy-prior speed-gain`` at its default θ), always evaluated.
PRIOR_NAME = f"speed-gain θ={DEFAULT_THRESHOLD:g} m (the learner's prior)"


@dataclasses.dataclass(frozen=True)
class Point:
    """One evaluated policy: name, v̄ [m/s], c̄ [], CAV lane changes, unsafe actions executed."""

    name: str
    velocity: float
    comfort: float
    lane_changes: int
    unsafe: int


def pareto_front(points: Sequence[Point]) -> list[bool]:
    """Whether each point is on the velocity–comfort Pareto frontier (no other point is ≥ in both, > in one).

    >>> pts = [Point("a", 1.0, 3.0, 0, 0), Point("b", 2.0, 2.0, 0, 0), Point("c", 1.5, 1.5, 0, 0)]
    >>> pareto_front(pts)
    [True, True, False]
    """
    flags = []
    for p in points:
        dominated = any(
            (q.velocity >= p.velocity and q.comfort >= p.comfort) and (q.velocity > p.velocity or q.comfort > p.comfort)
            for q in points
        )
        flags.append(not dominated)
    return flags


def acceptance_region(references: Sequence[Point]) -> tuple[float, float]:
    """``(v_required, c_required)``: a policy is accepted iff v̄ > v_required and c̄ ≥ c_required.

    >>> acceptance_region([Point("gap", 22.35, 2.983, 81, 0), Point("mobil", 22.38, 2.981, 110, 0)])
    (22.38, 2.983)
    """
    return max(p.velocity for p in references), max(p.comfort for p in references)


def in_region(point: Point, region: tuple[float, float]) -> bool:
    """Whether ``point`` lies in the acceptance ``region`` of :func:`acceptance_region`."""
    return point.velocity > region[0] and point.comfort >= region[1]


def paired_difference(values: Sequence[float], reference: Sequence[float]) -> tuple[float, float]:
    """``(mean, standard error)`` of the per-episode differences ``values - reference`` of two policies run on
    the same scenarios (paired: the scenario-to-scenario spread, which is much larger than the policies'
    difference, cancels). The standard error is ``std(d, ddof=1) / sqrt(n)`` (nan for one episode).

    >>> mean, se = paired_difference([22.1, 22.5, 22.3], [22.0, 22.3, 22.3])
    >>> round(mean, 6), round(se, 4)
    (0.1, 0.0577)
    """
    import numpy as np

    d = np.asarray(values, dtype=np.float64) - np.asarray(reference, dtype=np.float64)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"paired_difference needs two equal-length, non-empty episode lists, got shape {d.shape}")
    se = float(np.std(d, ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("nan")
    return float(d.mean()), se


def best_margin(points: Sequence[Point], region: tuple[float, float]) -> tuple[Point | None, float]:
    """The fastest point with c̄ ≥ c_required and its margin v̄ - v_required [m/s] (None, -inf if none)."""
    eligible = [p for p in points if p.comfort >= region[1]]
    if not eligible:
        return None, float("-inf")
    best = max(eligible, key=lambda p: p.velocity)
    return best, best.velocity - region[0]


def rule_grid(quick: bool = False, steps: int = 60) -> list[tuple[str, Callable[[int, int], Any]]]:
    """``(name, factory(n_agents, n_lanes))`` of the re-tuned rule policies (module docstring) for episodes of
    ``steps`` decisions."""
    from cavshield.env.vehicles.mobil import MOBILParams
    from cavshield.planner.baselines import (
        GapAcceptanceParams,
        IDMGapAcceptancePolicy,
        IDMMobilPolicy,
        ObservedMobilPolicy,
        QuietEnding,
        SpeedGainPolicy,
    )

    def gap(speed_gain: float, look_ahead: float):
        params = GapAcceptanceParams(speed_gain=speed_gain, look_ahead=look_ahead)

        def build(n_agents: int, n_lanes: int):
            policy = IDMGapAcceptancePolicy(n_agents, n_lanes, params)
            policy.name = f"gap Δv≥{speed_gain:g} look {look_ahead:g} m"
            return policy

        return build

    def mobil(politeness: float, threshold: float):
        params = MOBILParams(politeness=politeness, min_accel_gain=threshold)

        def build(n_agents: int, n_lanes: int):
            policy = IDMMobilPolicy(n_agents, n_lanes, mobil=params)
            policy.name = f"mobil p={politeness:g} Δa≥{threshold:g}"
            return policy

        return build

    def quiet(build, quiet_steps: int):
        def wrapped(n_agents: int, n_lanes: int):
            return QuietEnding(build(n_agents, n_lanes), steps, quiet_steps)

        return wrapped

    gap_grid = [(2.0, 100.0), (3.0, 100.0)] if quick else [(s, a) for s in (1.0, 2.0, 3.0) for a in (60.0, 100.0)]
    mobil_grid = [(1.0, 0.5), (1.0, 1.0)] if quick else [(p, t) for p in (0.0, 0.5, 1.0) for t in (0.2, 0.5, 1.0)]
    grid = [(f"gap Δv≥{s:g} look {a:g} m", gap(s, a)) for s, a in gap_grid if (s, a) != (1.0, 60.0)]
    grid += [(f"mobil p={p:g} Δa≥{t:g}", mobil(p, t)) for p, t in mobil_grid if (p, t) != (0.0, 0.2)]
    # time-aware variants: no lane change in the last ~1/6 of the episode (cavshield.planner.baselines.QuietEnding)
    quiet_steps = max(1, steps // 6)
    quiet_grid = [(1.0, 0.5)] if quick else [(1.0, 0.2), (1.0, 0.5), (0.0, 0.2)]
    grid += [
        (f"mobil p={p:g} Δa≥{t:g}, quiet last {quiet_steps}", quiet(mobil(p, t), quiet_steps)) for p, t in quiet_grid
    ]
    grid += [(f"idm-gap, quiet last {quiet_steps}", quiet(lambda n, k: IDMGapAcceptancePolicy(n, k), quiet_steps))]
    # MOBIL on the CAV's own observation (the learner's prior, cavshield.planner.incentive_features.mobil_proposals)
    grid += [
        ("obs-mobil p=1 Δa≥0.5", lambda n, k: ObservedMobilPolicy(n, k)),
        (f"obs-mobil p=1 Δa≥0.5, quiet last {quiet_steps}", quiet(lambda n, k: ObservedMobilPolicy(n, k), quiet_steps)),
    ]
    if not quick:  # a stricter threshold: the rule closest to the region's corner found (README)
        grid += [
            (
                f"obs-mobil p=1 Δa≥0.9, quiet last {quiet_steps}",
                quiet(lambda n, k: ObservedMobilPolicy(n, k, threshold=0.9), quiet_steps),
            )
        ]
    # the time-weighted speed-gain rule (cavshield.planner.speed_gain) at other thresholds θ than the prior's
    for theta in (160.0,) if quick else (80.0, 100.0, 160.0):
        grid += [
            (
                f"speed-gain θ={theta:g} m",
                lambda n, k, theta=theta: SpeedGainPolicy(n, k, horizon=steps, threshold=theta),
            )
        ]
    return grid


def run(
    episodes: int = 32,
    num_envs: int = 8,
    density: float = 0.3,
    cav_ratio: float = 0.6,
    policies: Sequence[str] = (),
    quick: bool = False,
    seed: int = 12345,
    steps: int = 60,
    progress: Callable[[Point], None] | None = None,
    grid: bool = True,
    scenario: str | None = None,
    v2v: str | None = None,
    merge: bool | None = None,
    merge_rules: Sequence[str] = MERGE_RULES,
    merge_horizons: Sequence[float] = MERGE_HORIZONS,
    merge_reaches: Sequence[str] = MERGE_REACHES,
    progress_paired: Callable[[str, float, float], None] | None = None,
    references: bool = True,
) -> dict[str, Any]:
    """Evaluate the references, the rule grid (``grid``; ``quick``: its short form) and ``policies`` (run
    directories) on ``scenario`` (None: the freeway) with V2V ``v2v`` (``on`` / ``off``; None: no occlusion);
    return the figures. Each point also carries its paired difference to the reference that sets the
    required velocity (``dv_mps``, ``dv_se``) and to the one that sets the required comfort (``dc``,
    ``dc_se``): means and standard errors over the episodes (:func:`paired_difference`). ``merge`` (None: when
    the scenario has obstacles, :func:`has_obstacles`) adds the merge variants of :func:`merge_grid` and every
    point's paired velocity difference to speed-gain (``dv_prior_mps``, ``dv_prior_se``), also reported as
    each point is done to ``progress_paired(name, mean, se)``. ``references`` False: no keep-lane and no
    ``REFERENCES``; speed-gain is the reference of both columns and of the region (the headroom alone)."""
    import torch

    from cavshield.planner.evaluate import EvalConfig, evaluate

    obstacles = has_obstacles(scenario)
    if v2v not in (None, "on", "off"):
        raise ValueError(f"--v2v must be 'on' or 'off', got {v2v!r}")
    merge = obstacles if merge is None else bool(merge)
    variants = merge_grid(steps, merge_rules, merge_horizons, merge_reaches) if merge else []
    torch.set_num_threads(1)

    episodes_of: dict[str, tuple[list[float], list[float]]] = {}

    def point(metrics: dict[str, Any], name: str) -> Point:
        result = Point(
            name,
            float(metrics["average_velocity_mps"]),
            float(metrics["comfort"]),
            int(metrics["lane_changes"]),
            int(metrics["unsafe_actions"]),
        )
        episodes_of[name] = (metrics["per_episode_velocity_mps"], metrics["per_episode_comfort"])
        if progress is not None:
            progress(result)
        if merge and progress_paired is not None and PRIOR_NAME in episodes_of:
            progress_paired(name, *paired_difference(episodes_of[name][0], episodes_of[PRIOR_NAME][0]))
        return result

    def config(policy: str) -> EvalConfig:
        return EvalConfig(
            policy=policy,
            cav_ratio=cav_ratio,
            density=density,
            episodes=episodes,
            steps=steps,
            num_envs=num_envs,
            seed=seed,
            scenario=scenario,
            v2v=v2v,
        )

    reference_names = REFERENCES if references else (PRIOR_NAME,)
    points = [point(evaluate(config(name)), name) for name in ("keep-lane",) + REFERENCES] if references else []
    points.append(point(evaluate(config("speed-gain")), PRIOR_NAME))
    rules = rule_grid(quick, steps) if grid else []
    points += [point(evaluate(config("rule"), rule_policy=build), name) for name, build in rules]
    points += [point(evaluate(config("rule"), rule_policy=build), name) for name, build in variants]
    points += [point(evaluate(config(path)), f"trained {path}") for path in policies]
    reference_points = [p for p in points if p.name in reference_names]
    region = acceptance_region(reference_points)
    fastest = max(reference_points, key=lambda p: p.velocity).name
    smoothest = max(reference_points, key=lambda p: p.comfort).name
    best, margin = best_margin([p for p in points if p.name not in reference_names], region)
    front = pareto_front(points)

    def paired(p: Point) -> dict[str, float]:
        dv, dv_se = paired_difference(episodes_of[p.name][0], episodes_of[fastest][0])
        dc, dc_se = paired_difference(episodes_of[p.name][1], episodes_of[smoothest][1])
        extra = {}
        if merge:
            extra["dv_prior_mps"], extra["dv_prior_se"] = paired_difference(
                episodes_of[p.name][0], episodes_of[PRIOR_NAME][0]
            )
        return {"dv_mps": dv, "dv_se": dv_se, "dc": dc, "dc_se": dc_se, **extra}

    where: dict[str, Any] = {} if scenario is None else {"scenario": scenario, "v2v": v2v, "num_envs": num_envs}
    if merge:
        names = {name for name, _ in variants}
        best_variant = max((p for p in points if p.name in names), key=lambda p: p.velocity, default=None)
        if best_variant is not None:
            gain, gain_se = paired_difference(episodes_of[best_variant.name][0], episodes_of[PRIOR_NAME][0])
            where |= {"best_merge_variant": best_variant.name, "headroom_mps": gain, "headroom_se": gain_se}
    return {
        "episodes": episodes,
        "steps": steps,
        "density": density,
        "cav_ratio": cav_ratio,
        "seed": seed,
        **where,
        "required_velocity_mps": region[0],
        "required_comfort": region[1],
        "velocity_reference": fastest,
        "comfort_reference": smoothest,
        "best_at_required_comfort": None if best is None else best.name,
        "best_margin_mps": margin,
        "points": [
            dict(dataclasses.asdict(p), pareto=f, accepted=in_region(p, region), **paired(p))
            for p, f in zip(points, front)
        ],
    }


def format_result(result: dict[str, Any]) -> str:
    """The table and headline of :func:`run`'s result (the name column widens for names over 42 characters)."""
    w = max([42] + [len(p["name"]) for p in result["points"]])
    world = "freeway"
    if "scenario" in result:
        world = f"{result['scenario']}, V2V {result['v2v'] or 'off (no occlusion)'}, {result['num_envs']} envs,"
    lines = [
        f"{world} ρ={result['density']}, CAV ratio {result['cav_ratio']}, {result['episodes']} episodes "
        f"(seed {result['seed']}), every policy shielded",
        f"  {'policy':<{w}} {'v̄ [m/s]':>9} {'c̄':>7} {'LCs':>5}  frontier  accepted  "
        f"{'Δv̄ vs ' + result['velocity_reference']:>18}  {'Δc̄ vs ' + result['comfort_reference']:>18}",
    ]
    for p in sorted(result["points"], key=lambda q: -q["velocity"]):
        lines.append(
            f"  {p['name']:<{w}} {p['velocity']:9.4f} {p['comfort']:7.4f} {p['lane_changes']:5d}  "
            f"{'*' if p['pareto'] else ' ':^8}  {'yes' if p['accepted'] else '':^8}  "
            f"{p['dv_mps']:+9.4f} ± {p['dv_se']:.4f}  {p['dc']:+9.4f} ± {p['dc_se']:.4f}"
        )
    lines.append("Δ: paired mean difference over the episodes ± its standard error")
    lines.append(
        f"acceptance region: v̄ > {result['required_velocity_mps']:.4f} m/s and c̄ ≥ {result['required_comfort']:.4f}"
    )
    name, margin = result["best_at_required_comfort"], result["best_margin_mps"]
    lines.append(
        "no other policy reaches the required comfort"
        if name is None
        else f"best velocity at the required comfort: {name}, margin {margin:+.4f} m/s over the required v̄"
    )
    if "dv_prior_mps" in result["points"][0]:
        lines += [
            f"headroom over speed-gain ({PRIOR_NAME}; the baselines merge with sensed knowledge within 300 m):",
            f"  {'policy':<{w}} {'v̄ [m/s]':>9} {'c̄':>7} {'LCs':>5}  {'Δv̄ vs speed-gain':>18}",
        ]
        for p in sorted(result["points"], key=lambda q: -q["dv_prior_mps"]):
            lines.append(
                f"  {p['name']:<{w}} {p['velocity']:9.4f} {p['comfort']:7.4f} {p['lane_changes']:5d}  "
                f"{p['dv_prior_mps']:+9.4f} ± {p['dv_prior_se']:.4f}"
            )
        if "best_merge_variant" in result:
            gain, se = result["headroom_mps"], result["headroom_se"]
            lines.append(
                f"headroom: best merge variant {result['best_merge_variant']}, {gain:+.4f} ± {se:.4f} m/s over "
                f"speed-gain ({gain / se if se > 0 else float('nan'):+.1f} SE, {result['episodes']} paired scenarios)"
            )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The command line of :func:`main`."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenario",
        default=None,
        metavar="NAME",
        help="a registered scenario (cavshield simulate --list-scenarios; default: the freeway); one with "
        "obstacles runs in the learning criteria's obstacle set-up (all CAVs, V2V on, 16 envs) and adds the "
        "merge variants",
    )
    parser.add_argument(
        "--v2v", choices=("on", "off"), default=None, help="shared vision (default: on with obstacles, else none)"
    )
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--steps", type=int, default=60, help="decisions per episode")
    parser.add_argument("--num-envs", type=int, default=None, help="default 8 (16 with obstacles)")
    parser.add_argument("--density", type=float, default=0.3)
    parser.add_argument("--cav-ratio", type=float, default=None, help="default 0.6 (1.0 with obstacles)")
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="RUN_DIR",
        help="also evaluate this trained checkpoint (repeatable)",
    )
    parser.add_argument("--quick", action="store_true", help="a short rule grid (9 rules instead of 23)")
    parser.add_argument(
        "--no-grid",
        action="store_true",
        help="no rule grid: only keep-lane, the two references, the learner's prior rule and the "
        "--policy checkpoints (the acceptance check)",
    )
    parser.add_argument(
        "--merge-only",
        action="store_true",
        help="no rule grid: keep-lane, the references, the prior and the merge variants (a scenario with obstacles)",
    )
    parser.add_argument(
        "--headroom-only",
        action="store_true",
        help="with --merge-only: no keep-lane and no idm-gap / idm-mobil references; speed-gain is the reference",
    )
    parser.add_argument(
        "--merge-rules",
        default=",".join(MERGE_RULES),
        metavar="R,..",
        help=f"rules of the merge variants (default {','.join(MERGE_RULES)})",
    )
    parser.add_argument(
        "--merge-horizons",
        default=",".join(f"{h:g}" for h in MERGE_HORIZONS),
        metavar="M,..",
        help="merge horizons of the merge variants [m] (default %(default)s)",
    )
    parser.add_argument(
        "--merge-reach",
        default=",".join(MERGE_REACHES),
        metavar="R,..",
        help="reaches of the merge variants: leader (the obstacle's immediate follower), lane (every CAV with the "
        "obstacle within the horizon in its lane) (default %(default)s)",
    )
    parser.add_argument("--json", default=None, metavar="PATH", help="also write the figures as JSON")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command line of the module."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        obstacles = has_obstacles(ns.scenario)
    except ValueError as error:
        parser.error(str(error))
    if ns.merge_only and not obstacles:
        parser.error(f"--merge-only needs a --scenario with obstacles, got {ns.scenario or 'the freeway'}")
    if ns.merge_only and (ns.quick or ns.no_grid):
        parser.error("--merge-only excludes --quick and --no-grid")
    if ns.headroom_only and not ns.merge_only:
        parser.error("--headroom-only needs --merge-only")
    try:
        horizons = tuple(float(h) for h in ns.merge_horizons.split(","))
    except ValueError:
        parser.error(f"--merge-horizons must be comma-separated numbers [m], got {ns.merge_horizons!r}")
    rules = tuple(r for r in ns.merge_rules.split(",") if r)
    reaches = tuple(r for r in ns.merge_reach.split(",") if r)
    try:
        merge_grid(ns.steps, rules, horizons, reaches)
    except ValueError as error:
        parser.error(str(error))
    setup = OBSTACLE_SETUP if obstacles else FREEWAY_SETUP
    cav_ratio = setup["cav_ratio"] if ns.cav_ratio is None else ns.cav_ratio
    num_envs = setup["num_envs"] if ns.num_envs is None else ns.num_envs
    v2v = setup["v2v"] if ns.v2v is None else ns.v2v
    from cavshield.shield.files import require_output_folder

    require_output_folder(parser, ns.json, "--json")  # a missing folder fails now, not after the measurement
    result = run(
        ns.episodes,
        num_envs,
        ns.density,
        cav_ratio,
        ns.policy,
        ns.quick,
        ns.seed,
        ns.steps,
        progress=lambda p: print(f"  … {p.name}: v̄ {p.velocity:.4f}, c̄ {p.comfort:.4f}", flush=True),
        progress_paired=lambda name, d, se: print(f"      Δv̄ vs speed-gain {d:+.4f} ± {se:.4f}", flush=True),
        grid=not (ns.no_grid or ns.merge_only),
        scenario=ns.scenario,
        v2v=v2v,
        merge=obstacles and not ns.no_grid,
        merge_rules=rules,
        merge_horizons=horizons,
        merge_reaches=reaches,
        references=not ns.headroom_only,
    )
    print(format_result(result))
    if ns.json:
        from cavshield.shield.files import write_text_atomic

        write_text_atomic(ns.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
