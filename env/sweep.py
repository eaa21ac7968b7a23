"""CAV-ratio × density sweep of the freeway scenario, for both CAV controllers in one run.

Every cell (controller, CAV ratio, density ρ) runs ``episodes`` episodes of ``steps`` control steps of the
:mod:`cavshield.env.scenarios.freeway` scenario through the proven shield (``ShieldedHook``, its ground-truth
audit at every step). All cells of one controller run as one batch (rows = cells × episodes; the
simulator's state holds a ring length and CAV mask per row). Episode ``e`` of every cell of a density
starts from the same random draws (seed ``seed + e``: positions, lanes, desired speeds), so cells differ
only in which slots are CAVs and in the controller: common random numbers, which make the differences
between ratios and controllers sharper than their standard errors suggest.

CAVs:

* longitudinal: the cooperative law (:mod:`cavshield.env.vehicles.cooperative`) with the leaders' accelerations from
  a :class:`cavshield.env.sensing.v2v.V2VChannel` (latency, loss, age: its own semantics), or IDM with the HDVs'
  parameters (the control case); the shield clips either every control step. Every CAV declares its
  b_ego in its messages; the shield (and the audit, and the cooperative law's target gap) use a fresh
  declaration in place of b_other for that leader (``shield.use_declared_brake``; Lemma L11);
* lateral (``cav_lanes``): ``"mobil"`` — at every decision step a CAV proposes the lane change that MOBIL
  would choose (highway-env's rule with the HDVs' parameters, over the CAV's own car-following model:
  :func:`mobil_car_following`; the planner's policy replaces it), and the shield maps the proposal (Φ); ``"keep"`` — CAVs always propose KL.

Per cell (mean ± standard error over the episodes, SE = sample std / √E): v̄ of all vehicles [m/s, mph],
flow ρ v̄ [veh/10 m · m/s], comfort c̄, lane changes and CAV ES steps per episode, and over all episodes:
unsafe actions executed (audit), collisions with a CAV at fault, minimum CAV headway [m].

Ceiling of the flow ratio: on a ring without overtaking a lane runs no faster than its slowest vehicle's
desired speed, so with lane keeping the flow at ratio 1 is at most ρ · mean_i min_{j in lane(i)} v0_j
(lanes of the initial state). :func:`flow_ceiling` computes it per episode from the very initial states
of the sweep. It is exact for lane keeping only: lane changes that move fast vehicles out of a slow lane
can beat it (they do at ρ = 0.6); at ρ = 0.9 no CAV finds a gap to change into, so it binds there.

Acceptance (issue 15), evaluated by :func:`acceptance` on the cooperative controller:

1. at every density, v̄ is non-decreasing in the CAV ratio within one standard error:
   v̄(r_{k+1}) >= v̄(r_k) - max(SE_k, SE_{k+1});
2. at the highest density, flow(ratio 1) >= 1.4 · flow(ratio 0) (printed beside the ceiling);
3. comfort at ratio 1 >= comfort of the IDM controller at ratio 1 (within one SE);
4. every cell: 0 unsafe actions executed, 0 collisions with a CAV at fault, minimum CAV headway >= D_s.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Callable

import numpy as np

from cavshield.env.metrics import COMFORT_THRESHOLD, MPH, EpisodeAccumulator, step_metrics
from cavshield.env.neighbours import find_neighbours
from cavshield.env.scenarios.freeway import FreewayConfig, initial_state
from cavshield.env.sensing.v2v import V2VChannel, V2VConfig
from cavshield.env.simulator import SimConfig, step
from cavshield.env.state import VEHICLE_LENGTH, TrafficState
from cavshield.env.vehicles.cooperative import CooperativeParams, LeaderBroadcast
from cavshield.env.vehicles.idm import IDMParams
from cavshield.env.vehicles.mobil import mobil_decision
from cavshield.shield.actions import Behaviour
from cavshield.shield.files import write_json_atomic, write_text_atomic
from cavshield.shield.params import ShieldParams

#: CAV controllers the sweep knows, by CLI name.
CONTROLLERS = ("cooperative", "idm")
#: CAV lane policies of the sweep.
CAV_LANE_POLICIES = ("mobil", "keep")
#: Flow ratio (ratio 1 / ratio 0 at the highest density) the acceptance asks for. []
REQUIRED_FLOW_RATIO = 1.4


#: MOBIL's incentive threshold Δa_th for the CAVs' lane proposals [m/s^2]. A lane change costs comfort
#: (Eq. 5 scores it 1 for its whole duration), so a CAV proposes one only for a clear gain: with
#: highway-env's 0.2 m/s^2 the cooperative CAVs changed lanes for marginal gains in dense traffic
#: (ρ = 0.6: 1.1 changes per episode, comfort below the IDM control's); 1.2 m/s^2 keeps the speed gain
#: (measured 2026-12-17, docs/experiments/2026-12-17-cooperative-cav-ratio-sweep.md).
CAV_LANE_CHANGE_GAIN = 1.2


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A sweep of the freeway scenario; validated in ``__post_init__``."""

    cav_ratios: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    """CAV ratios, each in [0, 1]."""
    densities: tuple[float, ...] = (0.3, 0.6, 0.9)  # [vehicles / 10 m]
    """Traffic densities ρ."""
    controllers: tuple[str, ...] = CONTROLLERS
    """CAV controllers to run (names in :data:`CONTROLLERS`)."""
    episodes: int = 8
    """Episodes per cell (the batch dimension; standard errors are over them)."""
    steps: int = 1200
    """Control steps per episode (0.1 s each: 120 s)."""
    seed: int = 0
    """Episode e starts from ``numpy.random.default_rng(seed + e)`` in every cell of a density."""
    n_vehicles: int = 30
    """N, vehicles on the ring."""
    n_lanes: int = 3
    """K, lanes."""
    cav_lanes: str = "mobil"
    """CAV lane policy: ``"mobil"`` or ``"keep"`` (module docstring)."""
    cav_lane_change_gain: float = CAV_LANE_CHANGE_GAIN  # [m/s^2]
    """MOBIL's incentive threshold Δa_th for the CAVs' lane proposals (the HDVs keep highway-env's 0.2)."""
    comfort_threshold: float = COMFORT_THRESHOLD  # [m/s^2]
    """Θ of the comfort metric."""
    cooperative: CooperativeParams = CooperativeParams()
    """Parameters of the cooperative controller."""
    v2v: V2VConfig = V2VConfig()
    """V2V channel model (latency, loss, range, maximum age) that delivers the leaders' accelerations."""
    shield: ShieldParams = ShieldParams()
    """Shield parameters (hook, audit, initial invariant)."""
    mpc: bool = False
    """Verify lane changes with the MPC as well (rules 1-3 already certify them; off for speed)."""

    def __post_init__(self) -> None:
        gain = self.cav_lane_change_gain
        if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not (math.isfinite(gain) and gain >= 0):
            raise ValueError(f"SweepConfig.cav_lane_change_gain must be a finite number >= 0, got {gain!r}")
        for name in ("cav_ratios", "densities", "controllers"):
            if not isinstance(getattr(self, name), tuple) or not getattr(self, name):
                raise ValueError(f"SweepConfig.{name} must be a non-empty tuple")
        for r in self.cav_ratios:
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0.0 <= r <= 1.0:
                raise ValueError(f"SweepConfig.cav_ratios: each ratio must be in [0, 1], got {r!r}")
        for d in self.densities:
            if isinstance(d, bool) or not isinstance(d, (int, float)) or not (math.isfinite(d) and d > 0):
                raise ValueError(f"SweepConfig.densities: each density must be > 0, got {d!r}")
        for c in self.controllers:
            if c not in CONTROLLERS:
                raise ValueError(f"SweepConfig.controllers: unknown controller {c!r} (known: {', '.join(CONTROLLERS)})")
        for name, low in (("episodes", 1), ("steps", 1), ("n_vehicles", 1), ("n_lanes", 1), ("seed", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"SweepConfig.{name} must be an int >= {low}, got {value!r}")
        if self.cav_lanes not in CAV_LANE_POLICIES:
            raise ValueError(f"SweepConfig.cav_lanes must be one of {CAV_LANE_POLICIES}, got {self.cav_lanes!r}")
        if not (math.isfinite(self.comfort_threshold) and self.comfort_threshold > 0):
            raise ValueError(f"SweepConfig.comfort_threshold must be > 0, got {self.comfort_threshold!r}")
        if self.cooperative.shield != self.shield:
            raise ValueError("SweepConfig.cooperative.shield must equal SweepConfig.shield (one certified gap)")
        for d in self.densities:  # FreewayConfig validates the density against N and K
            FreewayConfig(n_vehicles=self.n_vehicles, density=float(d), n_lanes=self.n_lanes, shield=self.shield)

    def sim_config(self, controller: str) -> SimConfig:
        """The simulator configuration of one controller."""
        cav = self.cooperative if controller == "cooperative" else IDMParams()
        return SimConfig(n_lanes=self.n_lanes, cav_controller=cav)


@dataclasses.dataclass(frozen=True)
class CellResult:
    """Results of one cell; ``per_episode`` maps metric names to ``(E,)`` arrays."""

    controller: str
    cav_ratio: float
    density: float
    per_episode: dict[str, np.ndarray]

    def mean(self, key: str) -> float:
        """Mean over the episodes."""
        return float(np.mean(self.per_episode[key]))

    def sem(self, key: str) -> float:
        """Standard error of the mean over the episodes (sample std / √E; 0 for E = 1)."""
        values = np.asarray(self.per_episode[key], dtype=float)
        return float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else 0.0


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """All cells of a sweep, and the flow ceiling per density."""

    config: SweepConfig
    cells: list[CellResult]
    ceiling_flow: dict[float, np.ndarray]
    """ρ → ``(E,)`` per-episode flow ceiling at ratio 1 (:func:`flow_ceiling`)."""
    wall_seconds: float = 0.0

    def cell(self, controller: str, cav_ratio: float, density: float) -> CellResult:
        """The cell of these coordinates."""
        for c in self.cells:
            if c.controller == controller and c.cav_ratio == cav_ratio and c.density == density:
                return c
        raise KeyError((controller, cav_ratio, density))


def flow_ceiling(state: TrafficState, speed_limit: float) -> np.ndarray:
    """``(B,)`` [veh/10 m · m/s]: ρ · mean_i min_{j in lane(i)} v0_j, the flow of lanes at their slowest v0."""
    v0 = np.minimum(state.desired_speed, speed_limit)
    lanes = int(state.lane.max()) + 1
    same = (state.lane[..., None] == np.arange(lanes)) & state.valid[..., None]  # (B, N, K)
    lane_min = np.where(same, v0[..., None], np.inf).min(axis=1)  # (B, K)
    own = np.take_along_axis(lane_min, state.lane, axis=1)
    count = np.maximum(state.valid.sum(axis=1), 1)
    mean_bound = np.where(state.valid, own, 0.0).sum(axis=1) / count
    return 10.0 * state.valid.sum(axis=1) / state.road_length * mean_bound


def _concat_states(states: list[TrafficState]) -> TrafficState:
    return TrafficState(
        **{f.name: np.concatenate([getattr(s, f.name) for s in states]) for f in dataclasses.fields(TrafficState)}
    )


def _cells(config: SweepConfig) -> list[tuple[float, float]]:
    return [(float(r), float(d)) for d in config.densities for r in config.cav_ratios]


def initial_states(config: SweepConfig) -> tuple[TrafficState, list[tuple[float, float]]]:
    """The batch of one controller: rows ``cell * E + e``; the cells (ratio, density) in row order."""
    cells = _cells(config)
    states = []
    for ratio, density in cells:
        freeway = FreewayConfig(
            n_vehicles=config.n_vehicles,
            cav_ratio=ratio,
            density=density,
            n_lanes=config.n_lanes,
            shield=config.shield,
        )
        for e in range(config.episodes):
            states.append(initial_state(freeway, 1, np.random.default_rng(config.seed + e)))
    return _concat_states(states), cells


def mobil_car_following(sim: SimConfig) -> IDMParams:
    """The car-following model MOBIL uses to predict a CAV's accelerations (its lane-change incentive).

    MOBIL (Kesting, Treiber, Helbing 2007) is defined over any car-following model. For IDM CAVs it is
    the HDVs' IDM. For cooperative CAVs it is IDM with the cooperative law's equilibrium gap behind a CAV
    leader: centre jam distance d0 = L + D_s + m0 (5 + 18.5 + 1 m) and time gap T = ρ + h_cacc (0.3 s),
    so that a CAV at its own target gap does not look to MOBIL as if it were braking hard (which made it
    change lanes for nothing). The same model is MOBIL's estimate for the new follower's braking; the
    shield's cut-in rule (RSS, rule 2) is what certifies the change.
    """
    law = sim.cav_controller
    if not isinstance(law, CooperativeParams):
        return sim.idm
    return dataclasses.replace(
        sim.idm,
        distance_wanted=VEHICLE_LENGTH + law.shield.min_headway + law.comfort_margin,
        time_wanted=law.shield.response_time + law.time_gap_cacc,
    )


def mobil_proposals(
    state: TrafficState, neighbours, sim: SimConfig, min_accel_gain: float = CAV_LANE_CHANGE_GAIN
) -> np.ndarray:
    """int64 ``(B, N)``: CL / CR where MOBIL would change lane, else KL (CAV slots; :func:`mobil_car_following`).

    ``min_accel_gain`` [m/s^2] is MOBIL's incentive threshold Δa_th for these proposals (:data:`CAV_LANE_CHANGE_GAIN`).
    """
    batch, n_vehicles = state.shape
    slots = np.broadcast_to(np.arange(n_vehicles), (batch, n_vehicles))
    desired = np.minimum(state.desired_speed, sim.speed_limit)
    mobil = dataclasses.replace(sim.mobil, min_accel_gain=min_accel_gain)
    offset = mobil_decision(state, neighbours, slots, sim.n_lanes, desired, mobil_car_following(sim), mobil)
    code = np.where(offset < 0, int(Behaviour.CL), np.where(offset > 0, int(Behaviour.CR), int(Behaviour.KL)))
    return np.where(state.is_cav & state.valid, code, int(Behaviour.KL)).astype(np.int64)


def _run_controller(
    config: SweepConfig, controller: str, progress: Callable[[int], None] | None
) -> tuple[list[CellResult], TrafficState]:
    from cavshield.env.safety.audit import audit_executed_actions
    from cavshield.env.safety.proven_shield import ShieldedHook
    from cavshield.env.safety.shield_inputs import declared_leader_brake

    sim = config.sim_config(controller)
    hook = ShieldedHook(config.shield, sim_config=sim, mpc=config.mpc)
    state, cells = initial_states(config)
    start = state
    batch, n_vehicles = state.shape
    rng = np.random.default_rng(config.seed)
    neighbours = find_neighbours(state, sim.n_lanes)
    # Every CAV declares its own b_ego in its messages (the shield uses it per leader where fresh, L11).
    channel = V2VChannel(config.v2v, batch, n_vehicles, declared_brake=config.shield.brake_ego)
    channel.step(state, neighbours, rng)
    accumulator = EpisodeAccumulator(batch, n_vehicles)
    unsafe_total = np.zeros(batch, dtype=np.int64)
    proposed = np.zeros(state.shape, dtype=np.int64)
    for k in range(config.steps):
        if config.cav_lanes == "mobil" and k % sim.decision_steps == 0:
            proposed = mobil_proposals(state, neighbours, sim, config.cav_lane_change_gain)
        broadcast = LeaderBroadcast.from_channel(channel, sim.dt * config.v2v.period_steps)
        new_state, info = step(state, proposed, sim, rng, hook, neighbours=neighbours, broadcast=broadcast)
        declared = declared_leader_brake(state, info.neighbours, broadcast, config.shield)
        audit = audit_executed_actions(state, info.neighbours, info.shield_output, config.shield, declared)
        metrics = step_metrics(new_state, info, unsafe=audit.unsafe, comfort_threshold=config.comfort_threshold)
        accumulator.add(metrics, collided=info.collision)
        unsafe_total += metrics.unsafe
        state, neighbours = new_state, info.neighbours_after
        if (k + 1) % config.v2v.period_steps == 0:
            channel.step(state, neighbours, rng)
        if progress is not None:
            progress(1)
    summary = accumulator.summary()
    e = config.episodes
    results = []
    for c, (ratio, density) in enumerate(cells):
        rows = slice(c * e, (c + 1) * e)
        per = {
            "mean_speed": summary["mean_speed"][rows],
            "mean_speed_mph": summary["mean_speed_mph"][rows],
            "flow": summary["flow"][rows],
            "comfort": summary["comfort"][rows],
            "lane_changes": summary["lane_changes"][rows].astype(float),
            "es_count": summary["es_count"][rows].astype(float),
            "unsafe": unsafe_total[rows].astype(float),
            "cav_at_fault_collision": summary["cav_at_fault_collision"][rows].astype(float),
            "collision": summary["collision"][rows].astype(float),
            "min_headway": summary["min_headway"][rows],
        }
        results.append(CellResult(controller, ratio, density, per))
    return results, start


def run_sweep(config: SweepConfig, progress: Callable[[int], None] | None = None) -> SweepResult:
    """Run every cell of ``config`` (module docstring); ``progress(n)`` is called after each batched step."""
    import time

    started = time.perf_counter()
    cells: list[CellResult] = []
    start = None
    for controller in config.controllers:
        results, start = _run_controller(config, controller, progress)
        cells.extend(results)
    e = config.episodes
    ceiling = {}
    order = _cells(config)
    for c, (ratio, density) in enumerate(order):
        if ratio == max(config.cav_ratios):
            rows = slice(c * e, (c + 1) * e)
            sub = TrafficState(**{f.name: getattr(start, f.name)[rows] for f in dataclasses.fields(TrafficState)})
            ceiling[density] = flow_ceiling(sub, config.sim_config(config.controllers[0]).speed_limit)
    return SweepResult(config, cells, ceiling, time.perf_counter() - started)


# ----- acceptance and reports ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Criterion:
    """One acceptance criterion: its name, whether it is met, and the measurement in words."""

    name: str
    met: bool
    detail: str


def acceptance(result: SweepResult) -> list[Criterion]:
    """The acceptance criteria of the module docstring, evaluated on the cooperative controller."""
    cfg = result.config
    if "cooperative" not in cfg.controllers:
        return []
    ratios = sorted(float(r) for r in cfg.cav_ratios)
    out = []
    for density in cfg.densities:
        cells = [result.cell("cooperative", r, float(density)) for r in ratios]
        drops = []
        for a, b in zip(cells, cells[1:], strict=False):
            tolerance = max(a.sem("mean_speed"), b.sem("mean_speed"))
            if b.mean("mean_speed") < a.mean("mean_speed") - tolerance:
                drops.append(f"{a.cav_ratio:g}->{b.cav_ratio:g}")
        speeds = " ".join(f"{c.mean('mean_speed'):.2f}" for c in cells)
        out.append(
            Criterion(
                f"v rises with the CAV ratio at rho={density:g}",
                not drops,
                f"v = {speeds} m/s" + (f"; drops beyond 1 SE at {', '.join(drops)}" if drops else ""),
            )
        )
    if 0.0 in ratios and 1.0 in ratios:
        rho = float(max(cfg.densities))
        low, high = result.cell("cooperative", 0.0, rho), result.cell("cooperative", 1.0, rho)
        measured = high.mean("flow") / low.mean("flow")
        ceiling = float(np.mean(result.ceiling_flow[rho])) / low.mean("flow")
        out.append(
            Criterion(
                f"flow(ratio 1) >= {REQUIRED_FLOW_RATIO:g} x flow(ratio 0) at rho={rho:g}",
                measured >= REQUIRED_FLOW_RATIO,
                f"measured {measured:.3f}x (ceiling {ceiling:.3f}x: lanes at their slowest desired speed)",
            )
        )
        if "idm" in cfg.controllers:
            worst = []
            for density in cfg.densities:
                coop, idm = result.cell("cooperative", 1.0, float(density)), result.cell("idm", 1.0, float(density))
                tolerance = max(coop.sem("comfort"), idm.sem("comfort"))
                worst.append((coop.mean("comfort") - idm.mean("comfort") + tolerance, density, coop, idm))
            bad = [f"rho={d:g}: {c.mean('comfort'):.3f} < {i.mean('comfort'):.3f}" for m, d, c, i in worst if m < 0]
            shown = ", ".join(f"{c.mean('comfort'):.3f} vs {i.mean('comfort'):.3f}" for _, _, c, i in worst)
            out.append(
                Criterion(
                    "comfort at ratio 1 >= idm's",
                    not bad,
                    "cooperative vs idm: " + shown + ("; " + "; ".join(bad) if bad else ""),
                )
            )
    unsafe = sum(int(c.per_episode["unsafe"].sum()) for c in result.cells)
    fault = sum(int(c.per_episode["cav_at_fault_collision"].sum()) for c in result.cells)
    headway = min(float(np.min(c.per_episode["min_headway"])) for c in result.cells)
    out.append(
        Criterion(
            "every cell: 0 unsafe actions, 0 CAV-at-fault collisions, min CAV headway >= D_s",
            unsafe == 0 and fault == 0 and headway >= cfg.shield.min_headway,
            f"unsafe {unsafe}, CAV-at-fault episodes {fault}, min CAV headway {headway:.2f} m "
            f"(D_s = {cfg.shield.min_headway:g} m), over both controllers",
        )
    )
    return out


#: Columns of the table / CSV: (key, header, format); mean ± SE for the first group.
_MEAN_COLUMNS = (
    ("mean_speed", "v [m/s]", "{:.2f}"),
    ("mean_speed_mph", "v [mph]", "{:.2f}"),
    ("flow", "flow", "{:.2f}"),
    ("comfort", "comfort", "{:.3f}"),
    ("lane_changes", "lane ch.", "{:.1f}"),
    ("es_count", "ES steps", "{:.1f}"),
)


def _cell_row(cell: CellResult) -> dict[str, float | str]:
    row: dict[str, float | str] = {
        "controller": cell.controller,
        "cav_ratio": cell.cav_ratio,
        "density": cell.density,
        "episodes": len(cell.per_episode["mean_speed"]),
    }
    for key, _, _ in _MEAN_COLUMNS:
        row[key] = cell.mean(key)
        row[key + "_se"] = cell.sem(key)
    row["unsafe"] = int(cell.per_episode["unsafe"].sum())
    row["cav_at_fault_collisions"] = int(cell.per_episode["cav_at_fault_collision"].sum())
    row["collision_episodes"] = int(cell.per_episode["collision"].sum())
    row["min_cav_headway"] = float(np.min(cell.per_episode["min_headway"]))
    return row


def format_table(result: SweepResult) -> str:
    """The per-cell table: one line per (density, ratio), controllers side by side."""
    cfg = result.config
    lines = []
    head = f"{'rho':>4} {'ratio':>5}"
    for controller in cfg.controllers:
        head += f" | {controller:^75}"
    lines.append(head)
    sub = f"{'':>4} {'':>5}"
    for _ in cfg.controllers:
        sub += (
            f" | {'v [m/s]':>12} {'v [mph]':>12} {'flow':>11} {'comfort':>13} {'lane ch.':>8} {'ES':>6}"
            f" {'unsafe':>6} {'fault':>5} {'min hw':>6}"
        )
    lines.append(sub)
    for density in cfg.densities:
        for ratio in cfg.cav_ratios:
            line = f"{density:>4g} {ratio:>5g}"
            for controller in cfg.controllers:
                c = result.cell(controller, float(ratio), float(density))
                row = _cell_row(c)
                hw = row["min_cav_headway"]
                line += (
                    f" | {row['mean_speed']:6.2f}±{row['mean_speed_se']:<5.2f}"
                    f" {row['mean_speed_mph']:6.2f}±{row['mean_speed_mph_se']:<5.2f}"
                    f" {row['flow']:5.2f}±{row['flow_se']:<5.2f}"
                    f" {row['comfort']:6.3f}±{row['comfort_se']:<6.3f}"
                    f" {row['lane_changes']:8.1f} {row['es_count']:6.1f}"
                    f" {row['unsafe']:6d} {row['cav_at_fault_collisions']:5d}"
                    f" {(f'{hw:6.2f}' if math.isfinite(hw) else '     -')}"
                )
            lines.append(line)
    return "\n".join(lines)


def report(result: SweepResult) -> str:
    """Header, table, flow ratio beside its ceiling, and the ACCEPTANCE lines."""
    cfg = result.config
    lines = [
        f"cavshield simulate --sweep: freeway, N={cfg.n_vehicles}, {cfg.n_lanes} lanes, {cfg.episodes} episodes x "
        f"{cfg.steps} steps of 0.1 s per cell, seed {cfg.seed}, CAV lanes: {cfg.cav_lanes}, shield: ShieldedHook "
        f"(audit every step), V2V latency {cfg.v2v.latency_steps} step(s), loss {cfg.v2v.loss_prob:g}",
        f"shield: b_ego {cfg.shield.brake_ego:g}, b_other {cfg.shield.brake_other:g} m/s^2, declared leader bounds "
        + (f"used (fresh <= {cfg.shield.declared_brake_max_age:g} s)" if cfg.shield.use_declared_brake else "not used"),
        "values: mean ± standard error over episodes; lane ch. / ES: per episode; unsafe / fault: totals; "
        "min hw: minimum CAV headway [m]; flow = rho * v [veh/10 m * m/s]; 1 mph = 0.44704 m/s",
        format_table(result),
    ]
    for controller in cfg.controllers:
        if 0.0 in cfg.cav_ratios and 1.0 in cfg.cav_ratios:
            rho = float(max(cfg.densities))
            low, high = result.cell(controller, 0.0, rho), result.cell(controller, 1.0, rho)
            ceiling = float(np.mean(result.ceiling_flow[rho]))
            lines.append(
                f"{controller}: flow at rho={rho:g}: ratio 1 / ratio 0 = {high.mean('flow'):.2f} / "
                f"{low.mean('flow'):.2f} = {high.mean('flow') / low.mean('flow'):.3f}x; ceiling "
                f"{ceiling:.2f} / {low.mean('flow'):.2f} = {ceiling / low.mean('flow'):.3f}x "
                f"(lanes at their slowest desired speed, {ceiling / rho:.2f} m/s)"
            )
    for criterion in acceptance(result):
        lines.append(f"ACCEPTANCE {'met' if criterion.met else 'NOT MET'}: {criterion.name} — {criterion.detail}")
    lines.append(f"wall time {result.wall_seconds:.1f} s")
    return "\n".join(lines)


def to_json(result: SweepResult) -> dict:
    """A JSON-ready dict: the configuration, every cell (means, SEs, totals, per-episode values), acceptance."""

    def clean(x):
        x = float(x)
        return x if math.isfinite(x) else None

    cfg = result.config
    return {
        "config": {
            "cav_ratios": list(cfg.cav_ratios),
            "densities": list(cfg.densities),
            "controllers": list(cfg.controllers),
            "episodes": cfg.episodes,
            "steps": cfg.steps,
            "seed": cfg.seed,
            "n_vehicles": cfg.n_vehicles,
            "n_lanes": cfg.n_lanes,
            "cav_lanes": cfg.cav_lanes,
            "comfort_threshold": cfg.comfort_threshold,
            "cooperative": {k: v for k, v in dataclasses.asdict(cfg.cooperative).items() if k != "shield"},
            "v2v": dataclasses.asdict(cfg.v2v),
            "shield": dataclasses.asdict(cfg.shield),
        },
        "cells": [
            {
                **{k: (clean(v) if isinstance(v, float) else v) for k, v in _cell_row(c).items()},
                "per_episode": {k: [clean(x) for x in v] for k, v in c.per_episode.items()},
            }
            for c in result.cells
        ],
        "ceiling_flow": {f"{d:g}": clean(np.mean(v)) for d, v in result.ceiling_flow.items()},
        "acceptance": [dataclasses.asdict(c) for c in acceptance(result)],
        "wall_seconds": result.wall_seconds,
    }


def to_csv(result: SweepResult) -> str:
    """One CSV row per cell (the columns of :func:`_cell_row`)."""
    rows = [_cell_row(c) for c in result.cells]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def write_outputs(result: SweepResult, json_path: str | None, csv_path: str | None) -> None:
    """Write the JSON and / or CSV atomically (temp file + rename)."""
    if json_path:
        write_json_atomic(json_path, to_json(result))
    if csv_path:
        write_text_atomic(csv_path, to_csv(result))


__all__ = [
    "CAV_LANE_POLICIES",
    "CONTROLLERS",
    "MPH",
    "CellResult",
    "Criterion",
    "SweepConfig",
    "SweepResult",
    "acceptance",
    "flow_ceiling",
    "format_table",
    "initial_states",
    "mobil_proposals",
    "report",
    "run_sweep",
    "to_csv",
    "to_json",
    "write_outputs",
]
