"""cavshield.planner.bench on a tiny batch: every figure is measured, positive, and the ratios are consistent."""

import pytest


def test_bench_measures_every_step_of_the_training_loop():
    from cavshield.planner.bench import run

    r = run(num_envs=2, repeats=1, threads=1, inner=1)
    for key in ("env_unshielded", "env_shielded", "act", "update", "train_step", "update_hidden_128"):
        assert r[key] > 0, key
    assert r["train_step"] == pytest.approx(r["env_shielded"] + r["act"] + r["update"])
    assert r["env_shielded_ratio_to_env_unshielded"] == pytest.approx(r["env_shielded"] / r["env_unshielded"])
    assert r["train_step_transitions_per_s"] == pytest.approx(2 / r["train_step"])
    assert r["obs_size"] == 215 and r["input_size"] == 215 + 9 and r["n_agents"] == 18
