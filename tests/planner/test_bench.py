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


def test_exclusive_timers_subtract_nested_calls_and_keep_phases(monkeypatch):
    """A nested call's time counts to the innermost wrapper only, and a call under a phase wrapper (validation)
    counts to that phase: the exclusive times add up to the outer call's time (on a fake clock)."""
    import types

    from cavshield.planner import bench

    clock = [0.0]
    fake = types.SimpleNamespace(perf_counter=lambda: clock[0], process_time=lambda: clock[0])
    monkeypatch.setattr(bench, "time", fake)

    def advance(seconds):
        clock[0] += seconds

    timers = bench._ExclusiveTimers()
    inner = timers.wrap("shield hook", lambda: advance(2.0))
    env = timers.wrap("env step", lambda: (advance(1.0), inner()))
    validation = timers.wrap("validation", lambda: (advance(0.5), env()))
    env()
    validation()
    # training: env step 1 s (its hook's 2 s subtracted), hook 2 s; validation: its own 0.5 s, env 1 s, hook 2 s
    assert timers.totals == {
        ("training", "env step"): [1.0, 1.0],
        ("training", "shield hook"): [2.0, 2.0],
        ("validation", "env step"): [1.0, 1.0],
        ("validation", "shield hook"): [2.0, 2.0],
        ("validation", "validation"): [0.5, 0.5],
    }
