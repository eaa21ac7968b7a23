"""The sections of the reproduction report: per artefact, the paper's numbers beside ours, a plot and the rows.

Each function takes an artefact (:mod:`cavshield.reproduce.grids`), the grid's results and the preset and
returns a :class:`cavshield.reproduce.tables.Section`: a Markdown table with the paper's figures from
:mod:`cavshield.reproduce.paper` beside ours, the plot (matplotlib, Agg), the raw rows, and a "where we differ"
list computed from the measured numbers. Statistics: mean ± standard error (sample std / √n) over seeds for
trained cells, over episodes for rule cells.
"""

from __future__ import annotations

import math

import numpy as np

from cavshield.reproduce import paper
from cavshield.reproduce.executor import GridRun
from cavshield.reproduce.grids import ALGORITHMS, DENSITY_BASELINES, Artefact, Preset
from cavshield.reproduce.learning import learning_section
from cavshield.reproduce.tables import Section, fmt, mean_se
from cavshield.reproduce.tables import results as _results
from cavshield.reproduce.tables import table as _table

#: 1 mph in m/s (DESIGN.md).
MPH = 0.44704  # [m/s]
#: Minimum headway D_s of the shield and of the paper's safe actor-critic [m].
D_S = paper.HEADWAY_SAFE_MIN


def _figure(ncols: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(5.2 * ncols, 3.8), squeeze=False)
    return fig, axes[0]


# ----- ratio table -------------------------------------------------------------------------------------------
def ratio_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Table 'tbl:mixed_setting' beside the sweep's v̄ [mph] and comfort per CAV ratio."""
    got = {round(c["ratio"], 6): r for c, r in _results(artefact, grid)}
    rows, table = [], []
    base = None
    for (_ratio, n_cav, _n_hdv, v_paper, c_paper), entry in zip(paper.RATIO_TABLE, artefact.entries):
        ours_ratio = entry.coords["ratio"]
        r = got.get(round(ours_ratio, 6))
        v, v_se = mean_se(r["per_episode"]["mean_speed_mph"]) if r else (math.nan, math.nan)
        c, c_se = mean_se(r["per_episode"]["comfort"]) if r else (math.nan, math.nan)
        if base is None:
            base = v
        row = dict(
            cav_ratio=ours_ratio,
            cavs_of_30=n_cav,
            paper_velocity_mph=v_paper,
            paper_comfort=c_paper,
            paper_velocity_rel=v_paper / paper.RATIO_TABLE[0][3],
            velocity_mph=v,
            velocity_mph_se=v_se,
            comfort=c,
            comfort_se=c_se,
            velocity_rel=v / base if base and math.isfinite(base) else math.nan,
            unsafe=sum(r["per_episode"]["unsafe"]) if r else None,
            cav_at_fault_collisions=sum(r["per_episode"]["cav_at_fault_collision"]) if r else None,
        )
        rows.append(row)
        table.append(
            [
                f"{ours_ratio:.2f} ({n_cav}/30)",
                f"{v_paper:.2f}",
                f"{c_paper:.2f}",
                f"{row['paper_velocity_rel']:.3f}",
                fmt(v, v_se),
                fmt(c, c_se, 3),
                fmt(row["velocity_rel"], digits=3),
            ]
        )
    text = _table(
        ["CAV ratio", "paper v̄ [mph]", "paper comfort", "paper v̄/v̄(0)", "ours v̄ [mph]", "ours comfort", "ours v̄/v̄(0)"],
        table,
    )
    text += (
        f"\n\nOurs: `cavshield simulate --sweep` cells (freeway ring, 30 vehicles, ρ = {preset.ratio_density:g}, "
        f"{preset.ratio_episodes} episodes × {preset.ratio_steps} control steps of 0.1 s per ratio, "
        "mean ± SE over episodes); CAVs: cooperative car following with V2V feed-forward, MOBIL lane-change "
        "proposals mapped by the shield Φ; HDVs: IDM + MOBIL."
    )
    diffs = []
    first, last = rows[0], rows[-1]
    if math.isfinite(first["velocity_mph"]) and math.isfinite(last["velocity_mph"]):
        gain_paper = 100 * (last["paper_velocity_rel"] - 1)
        gain_ours = 100 * (last["velocity_mph"] / first["velocity_mph"] - 1)
        diffs.append(
            f"v̄ from ratio 0 to 1: paper +{gain_paper:.1f} % ({first['paper_velocity_mph']:.2f} → "
            f"{last['paper_velocity_mph']:.2f} mph), ours {gain_ours:+.1f} % ({first['velocity_mph']:.2f} → "
            f"{last['velocity_mph']:.2f} mph)."
        )
        drops = [
            f"{a['cav_ratio']:.2f}→{b['cav_ratio']:.2f}"
            for a, b in zip(rows, rows[1:])
            if b["velocity_mph"] < a["velocity_mph"] - np.nanmax([a["velocity_mph_se"], b["velocity_mph_se"], 0.0])
        ]
        diffs.append(
            "the paper's v̄ rises at every step; ours "
            + (f"falls by more than 1 SE at {', '.join(drops)}." if drops else "never falls by more than 1 SE.")
        )
        diffs.append(
            f"comfort from ratio 0 to 1: paper {first['paper_comfort']:.2f} → {last['paper_comfort']:.2f}, "
            f"ours {first['comfort']:.3f} → {last['comfort']:.3f}."
        )
        diffs.append(
            f"absolute speeds: ours {first['velocity_mph']:.1f} mph at ratio 0 against the paper's "
            f"{first['paper_velocity_mph']:.2f}: a different simulator (our ring road, IDM/MOBIL HDVs with "
            "highway-env's desired speeds, vs CARLA's autopilot), so only the ratios and the shape compare."
        )
    diffs.append(
        "our CAVs here choose lanes by MOBIL through Φ, not by the trained actor-critic (the paper's CAVs all "
        "run its policy): this table measures what the shield and cooperative following buy at each ratio."
    )
    fig, (ax1, ax2) = _figure(2)
    x = [r["cav_ratio"] for r in rows]
    ax1.plot(x, [r["paper_velocity_rel"] for r in rows], "s--", label="paper (CARLA)")
    ax1.errorbar(
        x,
        [r["velocity_rel"] for r in rows],
        yerr=[r["velocity_mph_se"] / rows[0]["velocity_mph"] if rows[0]["velocity_mph"] else 0 for r in rows],
        fmt="o-",
        capsize=3,
        label="ours",
    )
    ax1.set(xlabel="CAV ratio", ylabel="v̄ / v̄(ratio 0)", title="average velocity, relative")
    ax2.plot(x, [r["paper_comfort"] for r in rows], "s--", label="paper (CARLA)")
    ax2.errorbar(
        x, [r["comfort"] for r in rows], yerr=[r["comfort_se"] for r in rows], fmt="o-", capsize=3, label="ours"
    )
    ax2.set(xlabel="CAV ratio", ylabel="average comfort", title="comfort")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return Section(text, rows, fig, diffs)


# ----- density figure ----------------------------------------------------------------------------------------
def _policies(preset: Preset) -> list[str]:
    return list(ALGORITHMS) + list(DENSITY_BASELINES)


def density_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Fig. 'idm': flow ρ·v̄ and comfort per ρ and policy (trained: over seeds; rules: over episodes)."""
    results = _results(artefact, grid)
    rows = []
    for rho in preset.densities:
        for policy in _policies(preset):
            cells = [r for c, r in results if c["rho"] == rho and c["policy"] == policy]
            if not cells:
                continue
            if policy in ALGORITHMS:  # one value per seed
                flow = mean_se([r["flow"] for r in cells])
                comfort = mean_se([r["comfort"] for r in cells])
            else:
                flow = mean_se([rho * v for v in cells[0]["per_episode_velocity_mps"]])
                comfort = mean_se(cells[0]["per_episode_comfort"])
            rows.append(
                dict(
                    rho=rho,
                    policy=policy,
                    n=len(cells) if policy in ALGORITHMS else len(cells[0]["per_episode_comfort"]),
                    flow=flow[0],
                    flow_se=flow[1],
                    comfort=comfort[0],
                    comfort_se=comfort[1],
                    velocity_mph=float(np.mean([r["average_velocity_mph"] for r in cells])),
                    unsafe_actions=int(sum(r["unsafe_actions"] for r in cells)),
                    collisions=int(sum(r["collisions"] for r in cells)),
                    cav_at_fault_collisions=int(sum(r["cav_at_fault_collisions"] for r in cells)),
                )
            )

    def cell(rho, policy):
        return next((r for r in rows if r["rho"] == rho and r["policy"] == policy), None)

    header = ["ρ"] + [f"{p} flow / comfort" for p in _policies(preset)]
    table = []
    for rho in preset.densities:
        line = [f"{rho:g}"]
        for policy in _policies(preset):
            r = cell(rho, policy)
            line.append(f"{fmt(r['flow'], r['flow_se'])} / {fmt(r['comfort'], r['comfort_se'], 3)}" if r else "–")
        table.append(line)
    text = _table(header, table)
    text += (
        "\n\nFlow = ρ·v̄ [veh/10 m · m/s]; comfort: Eq. 'comfort'. Trained policies: mean ± SE over "
        f"{len(preset.seeds)} seeds (each the mean of {preset.eval_episodes} evaluation episodes); rule "
        "policies: over the episodes. The paper's figure is not in the source; its claims (from the text): "
        + "; ".join(paper.DENSITY_FIGURE_CLAIMS)
        + "."
    )
    diffs = []
    lo, hi = min(preset.densities), max(preset.densities)
    for rho, claim in ((lo, "low"), (hi, "high")):
        safe, idm = cell(rho, "safe-ac"), cell(rho, "idm-gap")
        if safe and idm:
            df, dc = safe["flow"] - idm["flow"], safe["comfort"] - idm["comfort"]
            diffs.append(
                f"ρ = {rho:g} ({claim}): safe-ac − IDM+gap acceptance: flow {df:+.3f}, comfort {dc:+.4f} "
                f"(SEs {fmt(safe['flow_se'], digits=3)} / {fmt(idm['flow_se'], digits=3)})."
            )
    mad = [r for r in rows if r["policy"] == "maddpg"]
    safe_rows = [r for r in rows if r["policy"] == "safe-ac"]
    if mad and safe_rows:
        ratio = np.mean([m["flow"] for m in mad]) / max(1e-9, np.mean([s["flow"] for s in safe_rows]))
        collisions = sum(m["collisions"] for m in mad)
        diffs.append(
            f"MADDPG (unshielded): flow {ratio:.2f}× safe-ac's on average over ρ, {collisions} collisions in "
            "its evaluations (paper: flow and comfort close to 0, many collisions). Our MADDPG evaluation is "
            "greedy and auto-resets after a collision, so a collision costs one decision period's penalty, "
            "not the rest of the episode."
        )
    fig, (ax1, ax2) = _figure(2)
    for policy in _policies(preset):
        pts = [r for r in rows if r["policy"] == policy]
        if pts:
            xs = [r["rho"] for r in pts]
            ax1.errorbar(
                xs,
                [r["flow"] for r in pts],
                yerr=[np.nan_to_num(r["flow_se"]) for r in pts],
                fmt="o-",
                capsize=3,
                label=policy,
            )
            ax2.errorbar(
                xs,
                [r["comfort"] for r in pts],
                yerr=[np.nan_to_num(r["comfort_se"]) for r in pts],
                fmt="o-",
                capsize=3,
                label=policy,
            )
    ax1.set(xlabel="ρ [veh / 10 m]", ylabel="flow ρ·v̄", title=f"traffic flow, CAV ratio {preset.cav_ratio:g}")
    ax2.set(xlabel="ρ [veh / 10 m]", ylabel="comfort", title="comfort")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return Section(text, rows, fig, diffs)


# ----- unsafe-action table -----------------------------------------------------------------------------------
def _control_steps_per_decision() -> int:
    """Control steps of one decision period of the training runs (``Args.decision_period`` 1 s / dt 0.1 s)."""
    from cavshield.env.simulator import SimConfig
    from cavshield.planner.environments import TASK_DEFAULTS

    return int(round(TASK_DEFAULTS["decision_period"] / SimConfig().dt))


def unsafe_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Table 'tbl:number_feedback': unsafe actions per episode over the last 10 training episodes, and per 10⁶
    CAV control steps."""
    results = _results(artefact, grid)
    rows = []
    for rho in preset.densities:
        for algo in ALGORITHMS:
            cells = [(c, r) for c, r in results if c["rho"] == rho and c["policy"] == algo]
            per_episode, per_million, collisions = [], [], []
            for coords, r in cells:
                last = r["episodes"][-paper.UNSAFE_LAST_EPISODES :]
                num_envs = next(c.cell.num_envs for c in artefact.entries if c.coords == coords)
                steps = next(c.cell.steps for c in artefact.entries if c.coords == coords)
                unsafe = sum(e["unsafe"] for e in last)
                per_episode.append(unsafe / len(last) / num_envs)
                cav_steps = len(last) * num_envs * steps * r["n_agents"] * _control_steps_per_decision()
                per_million.append(1e6 * unsafe / max(1, cav_steps))
                collisions.append(sum(e["collisions"] for e in last) / len(last) / num_envs)
            if not cells:
                continue
            ep, mil, col = mean_se(per_episode), mean_se(per_million), mean_se(collisions)
            rows.append(
                dict(
                    rho=rho,
                    policy=algo,
                    seeds=len(cells),
                    paper_per_episode=paper.UNSAFE_TABLE.get(rho, (None, None))[ALGORITHMS.index(algo)],
                    per_episode=ep[0],
                    per_episode_se=ep[1],
                    per_million_cav_steps=mil[0],
                    per_million_cav_steps_se=mil[1],
                    collisions_per_episode=col[0],
                    unsafe_total_training=int(sum(r["summary"]["unsafe_total"] for _, r in cells)),
                )
            )

    def get(rho, algo):
        return next((r for r in rows if r["rho"] == rho and r["policy"] == algo), None)

    table = []
    for rho in preset.densities:
        s, m = get(rho, "safe-ac"), get(rho, "maddpg")
        ps, pm = paper.UNSAFE_TABLE.get(rho, (None, None))
        table.append(
            [
                f"{rho:g}",
                "–" if ps is None else str(ps),
                "–" if pm is None else str(pm),
                fmt(s["per_episode"], s["per_episode_se"], 1) if s else "–",
                fmt(m["per_episode"], m["per_episode_se"], 1) if m else "–",
                fmt(s["per_million_cav_steps"], s["per_million_cav_steps_se"], 0) if s else "–",
                fmt(m["per_million_cav_steps"], m["per_million_cav_steps_se"], 0) if m else "–",
                fmt(m["collisions_per_episode"], digits=2) if m else "–",
            ]
        )
    text = _table(
        [
            "ρ",
            "paper safe MARL",
            "paper MADDPG",
            "ours safe-ac / episode",
            "ours MADDPG / episode",
            "safe-ac / 10⁶ CAV steps",
            "MADDPG / 10⁶ CAV steps",
            "MADDPG collisions / episode",
        ],
        table,
    )
    text += (
        f"\n\nCounted as the paper does: unsafe actions executed (ground-truth audit: CAV control steps of 0.1 s "
        f"whose action the exact predicate rejects) per training episode, averaged over the last "
        f"{paper.UNSAFE_LAST_EPISODES} episodes (fewer if the run is shorter), MADDPG with the collision "
        f"penalty and its episode ended by a collision; our episode is one environment's {preset.train_steps} "
        f"decisions of 1 s (paper: up to {paper.UNSAFE_EPISODE_STEPS} steps). Also per 10⁶ CAV control "
        "steps, which does not depend on the episode length. Mean ± SE over seeds. The paper's ρ = 0.9 MADDPG "
        "count is from its text."
    )
    diffs = []
    safe_total = sum(r["unsafe_total_training"] for r in rows if r["policy"] == "safe-ac")
    diffs.append(f"safe-ac: {safe_total} unsafe actions executed in all its training (paper: 0 at every ρ).")
    mads = [r for r in rows if r["policy"] == "maddpg"]
    if len(mads) >= 2 and mads[0]["per_million_cav_steps"] > 0:
        growth = mads[-1]["per_million_cav_steps"] / mads[0]["per_million_cav_steps"]
        p0, p1 = paper.UNSAFE_TABLE.get(mads[0]["rho"]), paper.UNSAFE_TABLE.get(mads[-1]["rho"])
        paper_growth = f"{p1[1] / p0[1]:.1f}×" if p0 and p1 and p0[1] else "–"
        diffs.append(
            f"MADDPG's unsafe rate from ρ = {mads[0]['rho']:g} to {mads[-1]['rho']:g}: ours ×{growth:.1f} per CAV "
            f"step, paper {paper_growth} per episode; absolute counts differ because the episodes differ in "
            "length and vehicle count."
        )
    elif mads:
        diffs.append("MADDPG executed no unsafe action at the lowest density in these runs: no growth ratio.")
    fig, (ax,) = _figure(1)
    for algo in ALGORITHMS:
        pts = [r for r in rows if r["policy"] == algo]
        if pts:
            ax.errorbar(
                [r["rho"] for r in pts],
                [r["per_million_cav_steps"] for r in pts],
                yerr=[np.nan_to_num(r["per_million_cav_steps_se"]) for r in pts],
                fmt="o-",
                capsize=3,
                label=f"ours {algo}",
            )
    ax.set(xlabel="ρ [veh / 10 m]", ylabel="unsafe actions / 10⁶ CAV steps", title="unsafe actions executed")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return Section(text, rows, fig, diffs)


# ----- headway trace -----------------------------------------------------------------------------------------
def headway_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Fig. 'headway': minimum CAV headway per decision period, safe-ac vs MADDPG."""
    results = _results(artefact, grid)
    rows, table = [], []
    fig, (ax,) = _figure(1)
    for algo in ALGORITHMS:
        traces = [(c, r) for c, r in results if c["policy"] == algo]
        for k, (coords, r) in enumerate(traces):
            h = np.array([np.nan if v is None else v for v in r["min_headway_m"]], dtype=float)
            for t, v in enumerate(h):
                rows.append(
                    dict(policy=algo, seed=coords["seed"], period=t + 1, min_headway_m=v, collision=r["collision"][t])
                )
            ax.plot(
                np.arange(1, len(h) + 1),
                h,
                color="C0" if algo == "safe-ac" else "C3",
                alpha=1.0 if k == 0 else 0.35,
                label=algo if k == 0 else None,
            )
        if traces:
            mins = [np.nanmin([np.nan if v is None else v for v in r["min_headway_m"]]) for _, r in traces]
            below = sum(sum(1 for v in r["min_headway_m"] if v is not None and v < D_S) for _, r in traces)
            negative = sum(sum(1 for v in r["min_headway_m"] if v is not None and v < 0) for _, r in traces)
            collisions = sum(sum(r["collision"]) for _, r in traces)
            table.append([algo, fmt(*mean_se(mins)), f"{min(mins):.2f}", str(below), str(negative), str(collisions)])
    ax.axhline(D_S, color="k", ls=":", label=f"D_s = {D_S:g} m")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set(
        xlabel="decision period (1 s)",
        ylabel="min CAV headway [m]",
        title=f"minimum headway, ρ = {preset.headway_density:g}",
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    text = _table(
        ["policy", "min headway, mean ± SE over seeds [m]", "lowest [m]", "periods < D_s", "periods < 0", "collisions"],
        table,
    )
    text += (
        f"\n\nOne environment at ρ = {preset.headway_density:g} per seed, driven greedily by the trained policy "
        f"(safe-ac through Φ, MADDPG unshielded), {preset.headway_steps} decision periods of 1 s (the paper traces 500 "
        "time steps of unstated duration); per period the smallest forward "
        "one-hop headway of any CAV. Paper (text): " + "; ".join(paper.HEADWAY_CLAIMS) + "."
    )
    diffs = []
    for line in table:
        diffs.append(
            f"{line[0]}: lowest headway {line[2]} m (D_s = {D_S:g} m), {line[4]} periods with negative headway."
        )
    diffs.append(
        "a headway below D_s under the shield can come from an HDV cutting in (not the CAV's action; Φ then brakes); "
        "the paper's trace covers all vehicles, ours the CAVs' forward one-hop neighbours."
    )
    return Section(text, rows, fig, diffs)


# ----- reward curves -----------------------------------------------------------------------------------------
def reward_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Fig. 'reward_result': episodic return per training episode, mean ± SE over seeds."""
    results = _results(artefact, grid)
    rows, table = [], []
    fig, (ax,) = _figure(1)
    best = {}
    for algo in ALGORITHMS:
        runs = [r for c, r in results if c["policy"] == algo]
        if not runs:
            continue
        n = min(len(r["episodes"]) for r in runs)
        curves = np.array([[e["episodic_return"] for e in r["episodes"][:n]] for r in runs], dtype=float)
        mean = curves.mean(axis=0)
        se = curves.std(axis=0, ddof=1) / math.sqrt(len(runs)) if len(runs) > 1 else np.zeros(n)
        episodes = np.arange(1, n + 1)
        ax.plot(episodes, mean, label=f"{algo} ({len(runs)} seeds)")
        ax.fill_between(episodes, mean - se, mean + se, alpha=0.25)
        for k in range(n):
            rows.append(
                dict(policy=algo, episode=k + 1, episodic_return=mean[k], se=se[k] if len(runs) > 1 else math.nan)
            )
        peak = int(np.argmax(mean))
        best[algo] = mean[peak]
        table.append([algo, f"{mean[peak]:.2f}", str(peak + 1), f"{mean[-1]:.2f}"])
    ax.set(
        xlabel="training episode", ylabel="episodic return", title=f"training reward, ρ = {preset.headway_density:g}"
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    table.insert(0, ["paper safe MARL (text)", f"≈{paper.REWARD_SAFE_MAX:g}", str(paper.REWARD_SAFE_MAX_EPISODE), "–"])
    table.insert(1, ["paper MADDPG (text)", f"≈{paper.REWARD_MADDPG_MAX:g}", "–", "–"])
    text = _table(["policy", "max mean return", "episode of max", "last"], table)
    text += (
        f"\n\nEpisodic return: the sum over an episode's decisions of the reward r = w·v̄ + c̄ (minus the collision "
        f"penalty), mean over the environments; {preset.train_episodes} episodes of {preset.train_steps} decisions, "
        "mean ± SE over seeds (band). The paper's curves are not in the source; its numbers are from the text."
    )
    diffs = []
    if "safe-ac" in best and "maddpg" in best:
        diffs.append(
            f"max return safe-ac / MADDPG: ours {best['safe-ac']:.1f} / {best['maddpg']:.1f}; paper ≈"
            f"{paper.REWARD_SAFE_MAX:g} / ≈{paper.REWARD_MADDPG_MAX:g}. The paper's MADDPG episodes end at the first "
            "collision (about 5 s); ours end there too, the environment resets within the training episode, "
            "and a training episode's return is the mean over the environments' episodes that finished in it."
        )
    return Section(text, rows, fig, diffs)


# ----- obstacle at corner ------------------------------------------------------------------------------------
def obstacle_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Fig. 'lanechanging_corner': obstacle-corner scenario with and without sharing."""
    results = _results(artefact, grid)
    rows, table = [], []
    for share in (False, True):
        for policy in ("safe-ac", "speed-gain"):
            cells = [r for c, r in results if c["sharing"] == share and c["policy"] == policy]
            if cells:
                v, c = mean_se([r["average_velocity_mph"] for r in cells]), mean_se([r["comfort"] for r in cells])
                jam = mean_se([r.get("jam_vehicle_seconds", float("nan")) for r in cells])
                rows.append(
                    dict(
                        sharing=share,
                        policy=policy,
                        velocity_mph=v[0],
                        velocity_mph_se=v[1],
                        comfort=c[0],
                        comfort_se=c[1],
                        jam_vehicle_seconds=jam[0],
                        jam_vehicle_seconds_se=jam[1],
                    )
                )
                table.append(["on" if share else "off", policy, fmt(*v), fmt(*c, digits=3), fmt(*jam)])
    text = _table(["sharing", "policy", "v̄ [mph]", "comfort", "jam [veh-s]"], table)
    text += "\n\nPaper (text, no numbers): " + "; ".join(paper.OBSTACLE_CLAIMS) + "."
    return Section(text, rows, None, [])


# ----- perception --------------------------------------------------------------------------------------------
def perception_section(artefact: Artefact, grid: GridRun, preset: Preset) -> Section:
    """Table 'vision_result' beside ``cavshield.perception.bench``'s JSON."""
    results = _results(artefact, grid)
    if not results:
        return Section("no result (the cell failed: see Failed cells)", [])
    b = results[0][1]
    ours = {
        "lane segmentation": ("accuracy", b["lane_accuracy_pct"], b["fps"]["lanes"]),
        "3D object detection": ("BEV AP_R40@0.7", b["detector_ap"]["bev"]["AP_R40"], b["fps"]["detector"]),
        "3D object detection after pruning": (
            "BEV AP_R40@0.7",
            b["pruned_detector_ap"]["bev"]["AP_R40"],
            b["fps"]["pruned_detector"],
        ),
    }
    rows, table = [], []
    for model, (metric, value, speed) in paper.PERCEPTION_TABLE.items():
        om, ov, osp = ours[model]
        rows.append(
            dict(model=model, paper_metric=metric, paper_value=value, paper_fps=speed, metric=om, value=ov, fps=osp)
        )
        table.append([model, f"{metric} {value:g}", f"{speed:g}", f"{om} {ov:.2f}", f"{osp:.1f}"])
    text = _table(["model", "paper performance [%]", "paper speed [img/s]", "ours [%]", "ours [frames/s]"], table)
    text += (
        f"\n\nOurs: synthetic camera + LIDAR frames ({b['heldout_frames']} held out), one CPU thread; the "
        "paper: CARLA frames on an RTX 2080Ti. Speed-up of the pruned detector network: "
        f"paper {paper.PERCEPTION_SPEEDUP:g}×, ours {b['speedup_net']:.2f}× (end to end {b['speedup_e2e']:.2f}×)."
    )
    diffs = [
        f"pruning costs {b['bev_ap_r40_drop']:.2f} AP points here (paper: {76.5 - 73.6:.1f}).",
        "absolute frames/s compare a CPU thread with a GPU and our small networks with the paper's: only the "
        "speed-up ratio compares.",
    ]
    return Section(text, rows, None, diffs)


SECTIONS = {
    "ratio": ratio_section,
    "density": density_section,
    "unsafe": unsafe_section,
    "headway": headway_section,
    "reward": reward_section,
    "obstacle": obstacle_section,
    "learning": learning_section,
    "perception": perception_section,
}
