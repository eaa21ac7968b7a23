"""The paper's experimental figures (Han et al., AAAI-23, ``paper/shared-information-safe-behavior-planning.tex``,
Section "Experiment"), as data for the reproduction report.

Every number cites its table, figure or sentence. The paper's figures (Fig. "idm" density, Fig. "headway",
Fig. "reward_result", Fig. "lanechanging_corner") are not in the LaTeX source we have (empty
``\\includegraphics``): nothing here is read off a plot. Where the paper gives a figure's content only in its
text, the text's numbers and qualitative claims are recorded, marked ``from the text``.

Units as in the paper: velocity in mph, comfort the paper's Eq. "comfort" (3 / 2 / 1 / 0), headway in metres,
traffic density ρ "total number of vehicles / road length" (our unit: vehicles per 10 m, DESIGN.md).
"""

from __future__ import annotations

#: Table "tbl:mixed_setting" (system efficiency under CAV ratios): (CAV ratio, CAV number, HDV number,
#: average velocity [mph], average comfort []), 30 vehicles, averaged over 40000 time steps, all CAVs driven
#: by the safe actor-critic, HDVs CARLA's built-in autopilot.
RATIO_TABLE: tuple[tuple[float, int, int, float, float], ...] = (
    (0.0, 0, 30, 60.06, 2.61),
    (0.17, 5, 25, 61.82, 2.64),
    (0.33, 10, 20, 64.70, 2.68),
    (0.5, 15, 15, 65.14, 2.72),
    (0.67, 20, 10, 65.18, 2.74),
    (0.83, 25, 5, 65.53, 2.77),
    (1.0, 30, 0, 66.15, 2.81),
)
#: Vehicles of every row of :data:`RATIO_TABLE` (its CAV + HDV numbers).
RATIO_TABLE_VEHICLES = 30

#: Table "tbl:number_feedback" (total unsafe actions executed, averaged over the last 10 episodes of at most
#: 40000 time steps each): ρ → (safe MARL, MADDPG). ρ = 0.9 is not in the table; its MADDPG count is
#: from the text ("When ρ = 0.9, our approach has 0 unsafe actions while the MADDPG has 242976").
UNSAFE_TABLE: dict[float, tuple[int, int]] = {
    0.1: (0, 4416),
    0.2: (0, 9510),
    0.3: (0, 21897),
    0.4: (0, 43491),
    0.5: (0, 61689),
    0.6: (0, 91154),
    0.7: (0, 133135),
    0.8: (0, 191404),
    0.9: (0, 242976),  # from the text of Section "Safety Guarantee"
}
#: Maximum time steps of an episode of :data:`UNSAFE_TABLE` (Section "Safety Guarantee").
UNSAFE_EPISODE_STEPS = 40000
#: Episodes the unsafe counts are averaged over (the last ones of training; Section "Safety Guarantee").
UNSAFE_LAST_EPISODES = 10

#: Fig. "idm" (flow ρ·v̄ and comfort vs ρ at CAV ratio 0.6, safe MARL vs MADDPG vs IDM + gap acceptance):
#: the densities of the experiment, from the text of Section "Comparison Under Different Traffic Densities"
#: and of Table "tbl:number_feedback" (same sweep). The plotted values are not in the source.
DENSITY_FIGURE_RHO: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
#: CAV ratio of Fig. "idm" (from the text).
DENSITY_FIGURE_CAV_RATIO = 0.6
#: Fig. "idm", its claims from the text, in order.
DENSITY_FIGURE_CLAIMS: tuple[str, ...] = (
    "safe MARL has larger flow and better comfort than IDM + gap acceptance when rho is low",
    "as rho grows safe MARL gets worse but stays comparable with IDM; no significant difference near saturation",
    "MADDPG's flow and comfort are very small (positive, close to 0), with many collisions",
)

#: Fig. "headway" (minimum headway over all vehicles, first 500 time steps of one episode, ρ = 0.6), from
#: the text: the safe actor-critic's minimum is 18.5 m (its minimum car-following distance D_s); MADDPG's
#: headway goes negative (a collision).
HEADWAY_STEPS = 500
HEADWAY_DENSITY = 0.6
HEADWAY_SAFE_MIN = 18.5  # [m]
HEADWAY_CLAIMS: tuple[str, ...] = (
    "safe MARL: headway always > 0, minimum 18.5 m",
    "MADDPG: headway likely negative (collisions)",
)

#: Fig. "reward_result" (total episode reward during training), from the text: the safe actor-critic's
#: maximum is about 1940, first reached in episode 20; MADDPG's maximum is about 7 (collisions end its
#: episodes after about 5 s, the safe actor-critic's run the full length, about 30 minutes each).
REWARD_SAFE_MAX = 1940.0  # [] (about)
REWARD_SAFE_MAX_EPISODE = 20
REWARD_MADDPG_MAX = 7.0  # [] (about)

#: Table "vision_result": model → (metric name, value [%], speed [images / s]).
PERCEPTION_TABLE: dict[str, tuple[str, float, float]] = {
    "lane segmentation": ("accuracy", 95.82, 313.0),
    "3D object detection": ("mAP", 76.5, 28.0),
    "3D object detection after pruning": ("mAP", 73.6, 99.0),
}
#: Speed-up of the pruned detector (text of Section "CNN-Driven Shared Vision": "by 3.5x").
PERCEPTION_SPEEDUP = 3.5

#: Fig. "lanechanging_corner" (obstacle-at-corner), from the text: without sharing a jam forms in the left
#: lane; with shared vision the coming CAV changes lane before the corner. No numbers are given.
OBSTACLE_CLAIMS: tuple[str, ...] = (
    "without sharing: vehicles blocked in the left-most lane, a traffic jam",
    "with shared vision: the coming CAV changes lane before it enters the corner",
)
