"""The learning criteria of the reproduction: does the safe actor-critic learn what the rules cannot?

Three questions, each answered by a paired statistic over ≥ 3 training seeds:

1. **The reward curve rises.** For each seed s, R_s = mean return of the last k training episodes − mean of
   the first k (k = :data:`CURVE_WINDOW`); the criterion is mean_s R_s ≥ 3 SE_s (SE over seeds).
2. **The policy beats the best rule** (IDM + MOBIL, IDM + gap acceptance, speed-gain) in v̄ at no lower comfort,
   on the same evaluation scenarios (every cell of a comparison uses one scenario seed, so episode e is the
   same traffic for every policy). With d_{s,e} = v̄(policy of seed s, episode e) − v̄(rule, episode e):

   * gain = mean_{s,e} d_{s,e};
   * SE = max(SE over episodes of the seed-averaged d_e, SE over seeds of the episode-averaged d_s): the
     larger of the scenario noise and the training-seed noise;
   * the best rule is the rule of the highest mean v̄ on those scenarios; the criterion is gain ≥ 3 SE and a
     paired comfort difference ≥ 0.

   Worlds: the freeway at ρ = 0.3 and 0.6 (CAV ratio 0.6, cooperative CAVs; the density figure's cells), and
   obstacle-at-corner with sharing (all CAVs; policies trained there, :func:`learning_artefact`), in its variant
   :data:`OBSTACLE_SCENARIO`, where the stalled car's lane, bend and offset are drawn per episode: with the car
   always in one place a policy may learn that lane 0 is blocked from its own lane feature alone, and criterion 3
   could not tell whether the shared features matter.
3. **Shared features matter** (obstacle-at-corner): the same paired gain of the policy trained with the shared
   vision in its observation over the one trained without it (``share_vision`` False), both evaluated with
   V2V on; criterion gain ≥ 3 SE.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

#: Training episodes at each end of the reward curve that criterion 1 compares.
CURVE_WINDOW = 5
#: The rule policies a learned policy must beat (``cavshield.planner.baselines``).
LEARNING_RULES = ("idm-mobil", "idm-gap", "speed-gain")
#: Standard errors a gain must reach.
SIGNIFICANCE = 3.0
#: Freeway densities of criterion 2 [vehicles / 10 m].
FREEWAY_DENSITIES = (0.3, 0.6)
#: Density argument of the obstacle-corner cells [vehicles / 10 m] (the training default).
OBSTACLE_DENSITY = 0.3
#: Scenario of the obstacle-corner cells of criteria 2 and 3: the car's placement drawn per episode
#: (:class:`cavshield.env.scenarios.obstacle_corner.RandomObstacleCornerConfig`).
OBSTACLE_SCENARIO = "obstacle-corner-random"


@dataclasses.dataclass(frozen=True)
class PairedGain:
    """A paired difference over seeds × scenarios (module docstring, criterion 2)."""

    gain: float
    """mean_{s,e} d_{s,e}."""
    se_scenarios: float
    """SE over episodes of the seed-averaged differences (NaN for one episode)."""
    se_seeds: float
    """SE over seeds of the episode-averaged differences (NaN for one seed)."""
    seeds: int
    scenarios: int

    @property
    def se(self) -> float:
        """The larger of the two standard errors (NaN when neither is defined)."""
        finite = [x for x in (self.se_scenarios, self.se_seeds) if math.isfinite(x)]
        return max(finite) if finite else math.nan

    @property
    def significant(self) -> bool:
        """gain ≥ :data:`SIGNIFICANCE` · SE and gain > 0 (False when the SE is undefined)."""
        return math.isfinite(self.se) and self.gain > 0 and self.gain >= SIGNIFICANCE * self.se


def _se(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan


def paired_gain(learned: list[list[float]], reference: list[list[float]] | list[float]) -> PairedGain:
    """The paired gain of ``learned`` (per seed, per episode) over ``reference`` (one row per episode, or per
    seed and episode, e.g. another set of trained policies).

    >>> g = paired_gain([[2.0, 3.0], [4.0, 5.0]], [1.0, 1.0])
    >>> g.gain, g.se_scenarios, g.se_seeds
    (2.5, 0.5, 1.0)
    """
    a = np.asarray(learned, dtype=float)
    b = np.asarray(reference, dtype=float)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"paired_gain: learned must be seeds × episodes, got shape {a.shape}")
    if b.ndim == 1 and b.shape[0] == a.shape[1]:
        b = np.broadcast_to(b, a.shape)
    if b.shape != a.shape:
        raise ValueError(f"paired_gain: reference of shape {b.shape} does not pair with learned {a.shape}")
    d = a - b
    return PairedGain(float(d.mean()), _se(d.mean(axis=0)), _se(d.mean(axis=1)), a.shape[0], a.shape[1])


def reward_rise(curves: list[list[float]], window: int = CURVE_WINDOW) -> tuple[float, float, int]:
    """Mean over seeds of (last ``window`` − first ``window`` episodes' mean return), its SE over seeds, and
    the number of seeds; NaN when a curve is shorter than 2 · ``window``.

    >>> reward_rise([[0, 0, 1, 1], [0, 0, 3, 3]], window=2)
    (2.0, 1.0, 2)
    """
    rises = []
    for curve in curves:
        x = np.asarray(curve, dtype=float)
        if x.size < 2 * window:
            return math.nan, math.nan, len(curves)
        rises.append(x[-window:].mean() - x[:window].mean())
    r = np.asarray(rises)
    return (float(r.mean()) if r.size else math.nan), _se(r), r.size


def _per_episode(result: dict[str, Any], key: str) -> list[float]:
    return [float(x) for x in result[key]]


def compare_to_rules(learned: list[dict[str, Any]], rules: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """Criterion 2 for evaluation results of the learned policies (one per seed) and of the rules (by name), all
    on the same scenarios; None when a side is missing."""
    if not learned or not rules:
        return None
    best = max(rules, key=lambda name: float(np.mean(rules[name]["per_episode_velocity_mps"])))
    velocity = paired_gain(
        [_per_episode(r, "per_episode_velocity_mps") for r in learned],
        _per_episode(rules[best], "per_episode_velocity_mps"),
    )
    comfort = paired_gain(
        [_per_episode(r, "per_episode_comfort") for r in learned], _per_episode(rules[best], "per_episode_comfort")
    )
    return {
        "best_rule": best,
        "velocity": velocity,
        "comfort": comfort,
        "met": velocity.significant and comfort.gain >= 0.0,
    }


def format_gain(g: PairedGain, digits: int = 3) -> str:
    """``+0.441 ± 0.033 m/s (13.4 SE; 3 seeds × 256 scenarios)``."""
    ratio = g.gain / g.se if math.isfinite(g.se) and g.se > 0 else math.nan
    sig = f"{ratio:.1f} SE" if math.isfinite(ratio) else "SE undefined"
    return f"{g.gain:+.{digits}f} ± {g.se:.{digits}f} ({sig}; {g.seeds} seeds × {g.scenarios} scenarios)"


def learning_rows(
    freeway: dict[float, tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]],
    obstacle: tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, dict[str, Any]]] | None,
    curves: dict[str, list[list[float]]],
) -> list[dict[str, Any]]:
    """Every criterion as a row: ``criterion``, ``world``, ``measured`` (text), ``met`` and the raw numbers.

    ``freeway``: ρ → (learned results per seed, rule results by name); ``obstacle``: (learned with shared
    features per seed, learned without per seed, rule results by name); ``curves``: world → reward curves."""
    rows: list[dict[str, Any]] = []
    for world, world_curves in curves.items():
        rise, se, n = reward_rise(world_curves)
        met = math.isfinite(se) and rise > 0 and rise >= SIGNIFICANCE * se
        rows.append(
            dict(
                criterion=f"reward curve: last {CURVE_WINDOW} − first {CURVE_WINDOW} episodes ≥ 3 SE",
                world=world,
                measured=(f"{rise:+.2f} ± {se:.2f}" if math.isfinite(se) else f"{rise:+.2f}, SE undefined")
                + f" ({n} seeds)",
                met=met,
                gain=rise,
                se=se,
            )
        )
    worlds = [(f"freeway ρ = {rho:g}", *freeway[rho]) for rho in sorted(freeway)]
    if obstacle is not None:
        worlds.append(("obstacle-corner, sharing on", obstacle[0], obstacle[2]))
    for world, learned, rules in worlds:
        comparison = compare_to_rules(learned, rules)
        if comparison is None:
            continue
        v, c = comparison["velocity"], comparison["comfort"]
        rows.append(
            dict(
                criterion=f"v̄ over the best rule ≥ 3 SE, comfort not lower (best: {comparison['best_rule']})",
                world=world,
                measured=f"v̄ {format_gain(v)} m/s; comfort {c.gain:+.4f} ± {c.se:.4f}",
                met=comparison["met"],
                gain=v.gain,
                se=v.se,
                comfort_gain=c.gain,
                comfort_se=c.se,
            )
        )
    if obstacle is not None and obstacle[0] and obstacle[1]:
        ablation = paired_gain(
            [_per_episode(r, "per_episode_velocity_mps") for r in obstacle[0]],
            [_per_episode(r, "per_episode_velocity_mps") for r in obstacle[1]],
        )
        rows.append(
            dict(
                criterion="shared features in the observation: v̄ over the ablation ≥ 3 SE",
                world="obstacle-corner, sharing on",
                measured=f"v̄ {format_gain(ablation)} m/s",
                met=ablation.significant,
                gain=ablation.gain,
                se=ablation.se,
            )
        )
    return rows


def learning_section(artefact, grid, preset):
    """The report's section of the learning criteria (:class:`cavshield.reproduce.tables.Section`): one row per
    criterion and world, MET or NOT MET, with the measured gain and its standard error."""
    from cavshield.reproduce.tables import Section, results, table

    found = results(artefact, grid)
    freeway: dict[float, tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]] = {}
    for rho in sorted({c["rho"] for c, _ in found if c.get("world") == "freeway"}):
        learned = [r for c, r in found if c.get("world") == "freeway" and c["rho"] == rho and c["policy"] == "safe-ac"]
        rules = {c["policy"]: r for c, r in found if c.get("world") == "freeway" and c["rho"] == rho}
        rules.pop("safe-ac", None)
        freeway[rho] = (learned, rules)
    obstacle = None
    if any(c.get("world") == "obstacle" for c, _ in found):
        on = [r for c, r in found if c.get("world") == "obstacle" and c["policy"] == "safe-ac"]
        off = [r for c, r in found if c.get("world") == "obstacle" and c["policy"] == "safe-ac without shared features"]
        rules = {c["policy"]: r for c, r in found if c.get("world") == "obstacle" and c["policy"] in LEARNING_RULES}
        obstacle = (on, off, rules)
    curves: dict[str, list[list[float]]] = {}
    for c, r in found:
        if "curve" in c:
            curves.setdefault(c["curve"], []).append([float(e["episodic_return"]) for e in r["episodes"]])
    rows = learning_rows(freeway, obstacle, curves)
    text = table(
        ["criterion", "world", "measured", ""],
        [[r["criterion"], r["world"], r["measured"], "MET" if r["met"] else "NOT MET"] for r in rows],
    )
    text += (
        "\n\nPaired statistics (`cavshield.reproduce.learning`): every policy of a world runs the same scenarios; "
        "the SE is the larger of the scenario SE and the training-seed SE. Freeway: the density figure's "
        f"evaluations ({preset.eval_episodes} scenarios per seed); obstacle-at-corner: policies trained there "
        f"({preset.learning_train_episodes} episodes, V2V on), {preset.learning_eval_episodes} scenarios each. "
        "How much room the rules leave is measured by the rule-policy frontier "
        "(`python -m cavshield.planner.frontier --density RHO`): where every rule lies within the noise, no "
        "lane policy can beat them by 3 SE."
    )
    return Section(text, rows, None, [])
