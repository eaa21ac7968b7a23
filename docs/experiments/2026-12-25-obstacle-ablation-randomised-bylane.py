"""Per obstacle lane / bend: paired v̄ differences of the evaluation cells of 2026-12-25-obstacle-ablation-randomised.py (read from its cell cache OUT).

usage: python docs/experiments/2026-12-25-obstacle-ablation-randomised-bylane.py OUT EVAL_EPISODES SEEDS"""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from cavshield.planner.environments import episode_seed, make_env, task_args
from cavshield.reproduce.cells import cell_hash
from cavshield.reproduce.executor import read_cached
from cavshield.reproduce.grids import PRESETS, build_artefacts
from cavshield.reproduce.learning import OBSTACLE_SCENARIO

out, n_eval, seeds = Path(sys.argv[1]), int(sys.argv[2]), tuple(int(s) for s in sys.argv[3].split(","))
preset = dataclasses.replace(PRESETS["standard"], learning_eval_episodes=n_eval, seeds=seeds)
learning = next(a for a in build_artefacts(preset) if a.name == "learning")
obst = [e for e in learning.entries if e.coords.get("world") == "obstacle"]
v = lambda e: np.asarray(read_cached(out, cell_hash(e.cell))["result"]["per_episode_velocity_mps"], float)
on = np.stack([v(e) for e in obst if e.coords["policy"] == "safe-ac"])
off = np.stack([v(e) for e in obst if e.coords["policy"] == "safe-ac without shared features"])
rule = {e.coords["policy"]: v(e) for e in obst if e.coords["policy"] in ("idm-mobil", "idm-gap", "speed-gain")}
cell = obst[0].cell
args = task_args(
    {},
    num_envs=cell.num_envs,
    steps=cell.steps,
    cav_ratio=1.0,
    density=cell.density,
    scenario=OBSTACLE_SCENARIO,
    v2v="on",
    shielded=True,
)
env = make_env(args, batch_size=cell.num_envs, seed=cell.seed, shielded=True)
lanes, bends = [], []
for r in range(int(np.ceil(cell.episodes / cell.num_envs))):
    env.reset(seed=episode_seed(cell.seed, 1_000_000 + r))
    st = env.state
    slot = st.is_obstacle
    lanes.append(st.lane[slot])
    rear = np.mod(st.s[slot] - st.length[slot] / 2, st.road_length)
    bends.append(np.where(np.mod(rear - st.road_length / 2, st.road_length) < st.road_length / 2, 1, 2))
lanes, bends = np.concatenate(lanes)[: cell.episodes], np.concatenate(bends)[: cell.episodes]
best = max(rule, key=lambda k: rule[k].mean())
print(
    f"{cell.episodes} scenarios; obstacle lanes {np.bincount(lanes).tolist()}, bends 1/2 {np.bincount(bends)[1:].tolist()}"
)
for k in range(3):
    m = lanes == k
    d_ab = (on - off)[:, m].mean(axis=0)
    d_rule = (on - rule[best])[:, m].mean(axis=0)
    d_off_rule = (off - rule[best])[:, m].mean(axis=0)
    se = lambda x: x.std(ddof=1) / np.sqrt(x.size)
    print(
        f"car in lane {k} ({m.sum()} scenarios): with − without shared features {d_ab.mean():+.3f} ± {se(d_ab):.3f} m/s "
        f"(scenario SE); with − {best} {d_rule.mean():+.3f} ± {se(d_rule):.3f}; without − {best} "
        f"{d_off_rule.mean():+.3f} ± {se(d_off_rule):.3f}"
    )
