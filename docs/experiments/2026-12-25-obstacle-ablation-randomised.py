"""Train and evaluate only the obstacle-corner cells of `cavshield reproduce --standard`'s learning artefact,
then print criteria 2 (obstacle world) and 3 (ablation) with cavshield.reproduce.learning.paired_gain.

usage: python docs/experiments/2026-12-25-obstacle-ablation-randomised.py OUT [EVAL_EPISODES [SEEDS]]   (defaults: the preset's learning_eval_episodes and seeds;
SEEDS comma-separated, e.g. 1,2)"""

import dataclasses
import sys

import numpy as np

from cavshield.reproduce.cells import cell_hash
from cavshield.reproduce.executor import run_grid
from cavshield.reproduce.grids import PRESETS, all_cells, build_artefacts
from cavshield.reproduce.learning import (
    LEARNING_RULES,
    OBSTACLE_SCENARIO,
    compare_to_rules,
    format_gain,
    paired_gain,
)

out = sys.argv[1]
preset = PRESETS["standard"]
if len(sys.argv) > 2:
    preset = dataclasses.replace(preset, learning_eval_episodes=int(sys.argv[2]))
if len(sys.argv) > 3:
    preset = dataclasses.replace(preset, seeds=tuple(int(s) for s in sys.argv[3].split(",")))
print(
    f"preset {preset.name}: seeds {preset.seeds}, {preset.learning_train_episodes} training episodes x "
    f"{preset.train_steps} decisions x {preset.train_envs} envs, {preset.learning_eval_episodes} eval scenarios"
)
learning = next(a for a in build_artefacts(preset) if a.name == "learning")
entries = [
    e for e in learning.entries if e.coords.get("world") == "obstacle" or e.coords.get("curve") == OBSTACLE_SCENARIO
]
cells = all_cells([dataclasses.replace(learning, entries=tuple(entries))])
print(f"{len(cells)} cells:", *[c.label() for c in cells], sep="\n  ", flush=True)
grid = run_grid(cells, out, num_cpus=2, progress=False)
print(f"grid wall time {grid.wall_seconds:.0f} s", flush=True)
rec = {cell_hash(e.cell): grid.records[cell_hash(e.cell)] for e in entries}
for r in rec.values():
    print(r["label"], r["status"], f"{r['wall_s']:.0f} s" if r.get("wall_s") else "", r.get("error") or "")
res = lambda e: rec[cell_hash(e.cell)]["result"]
obst = [e for e in entries if e.coords.get("world") == "obstacle"]
on = [res(e) for e in obst if e.coords["policy"] == "safe-ac"]
off = [res(e) for e in obst if e.coords["policy"] == "safe-ac without shared features"]
rules = {e.coords["policy"]: res(e) for e in obst if e.coords["policy"] in LEARNING_RULES}
v = lambda r: [float(x) for x in r["per_episode_velocity_mps"]]
c = lambda r: [float(x) for x in r["per_episode_comfort"]]
for name, r in [
    *((f"safe-ac seed {i + 1}", x) for i, x in enumerate(on)),
    *((f"ablation seed {i + 1}", x) for i, x in enumerate(off)),
    *rules.items(),
]:
    print(
        f"{name:22s} v̄ {np.mean(v(r)):.3f} m/s  comfort {np.mean(c(r)):.4f}  unsafe {r.get('unsafe_actions')}  "
        f"cav-at-fault {r.get('cav_at_fault_collisions')}"
    )
cmp_on = compare_to_rules(on, rules)
print(
    f"criterion 2, shared features, v̄ over the best rule ({cmp_on['best_rule']}): {format_gain(cmp_on['velocity'])} m/s; "
    f"comfort {cmp_on['comfort'].gain:+.4f} ± {cmp_on['comfort'].se:.4f}; {'MET' if cmp_on['met'] else 'NOT MET'}"
)
cmp_off = compare_to_rules(off, rules)
print(
    f"   (ablation, v̄ over the best rule ({cmp_off['best_rule']}): {format_gain(cmp_off['velocity'])} m/s; "
    f"comfort {cmp_off['comfort'].gain:+.4f} ± {cmp_off['comfort'].se:.4f})"
)
ab = paired_gain([v(r) for r in on], [v(r) for r in off])
print(
    f"criterion 3, shared features: v̄ over the ablation: {format_gain(ab)} m/s; {'MET' if ab.significant else 'NOT MET'}"
)
abc = paired_gain([c(r) for r in on], [c(r) for r in off])
print(f"   comfort over the ablation: {abc.gain:+.4f} ± {abc.se:.4f}")
for i, (a, b) in enumerate(zip(on, off)):
    g = paired_gain([v(a)], v(b))
    print(f"   seed {i + 1}: v̄ with − without shared features {format_gain(g)} m/s")
for e in entries:
    if "curve" in e.coords:
        r = rec[cell_hash(e.cell)]["result"]
        ret = [round(float(x["episodic_return"]), 1) for x in r["episodes"]]
        print(f"train seed {e.coords['seed']} returns {ret}")
