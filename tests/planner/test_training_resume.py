"""Checkpoints and exact resume of ``cavshield train`` (cavshield.planner.checkpoint, train_maddpg): a killed run
resumed equals the uninterrupted one, corrupt and foreign checkpoints are refused."""

import os

import pytest
import torch

from cavshield.planner.checkpoint import CheckpointError, load_checkpoint, save_atomic
from cavshield.planner.train_maddpg import Args, main
from tests.planner.fake_env import factory
from tests.planner.training_helpers import (
    tiny,
)


def test_checkpoint_round_trip_and_corruption(tmp_path):
    """A training checkpoint reloads with weights_only=True to identical weights; corrupt/missing files raise."""
    args = tiny(tmp_path, episodes=1)
    main(args, factory())
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert ckpt["obs_size"] == 4 and ckpt["counters"]["global_step"] == 10
    assert not [p for p in os.listdir(tmp_path / "run") if p.endswith(".tmp")]  # atomic write left no temp file
    save_atomic({"format": "cavshield-planner-v1", "x": torch.ones(2)}, tmp_path / "a.pt")
    assert torch.equal(load_checkpoint(tmp_path / "a.pt")["x"], torch.ones(2))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_resume_after_kill_equals_uninterrupted_run(tmp_path):
    """Stopping after 2 of 5 episodes and resuming gives the same weights, logs and buffer as one run."""
    full = tiny(tmp_path, "full", episodes=5)
    main(full, factory())
    part = tiny(tmp_path, "part", episodes=5, stop_after_episodes=2)
    main(part, factory())
    # a killed run may have logged past its checkpoint: simulate a stale tail that resume must drop
    with open(tmp_path / "part" / "scalars.csv", "a") as handle:
        handle.write("charts/episodic_return,999.0,35\n")
    main(tiny(tmp_path, "part", episodes=5, resume=True), factory())
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "part" / "checkpoint.pt")
    assert a["counters"]["global_step"] == b["counters"]["global_step"] == 50
    for name in ("actor", "critic", "target_actor", "target_critic"):
        for key, value in a["learner"][name].items():
            assert torch.equal(value, b["learner"][name][key]), (name, key)
    assert (tmp_path / "full" / "episodes.csv").read_text() == (tmp_path / "part" / "episodes.csv").read_text()

    def deterministic_rows(run):  # perf/ keys are wall-clock rates, everything else must match exactly
        text = (tmp_path / run / "scalars.csv").read_text().splitlines()
        return [line for line in text if not line.startswith("perf/")]

    assert deterministic_rows("full") == deterministic_rows("part")
    ba = load_checkpoint(tmp_path / "full" / "buffer.pt")["buffer"]
    bb = load_checkpoint(tmp_path / "part" / "buffer.pt")["buffer"]
    assert all(torch.equal(ba[k], bb[k]) for k in ba)


def test_a_start_killed_before_its_first_checkpoint_leaves_nothing_behind(tmp_path):
    """A run killed before it wrote a checkpoint starts afresh in the same directory: its logs and its best
    policy are those of one uninterrupted run, not the killed start's rows with a second header."""
    main(tiny(tmp_path, "full", episodes=3), factory())
    main(tiny(tmp_path, "part", episodes=3, stop_after_episodes=2), factory())
    for name in ("checkpoint.pt", "buffer.pt"):  # as if killed before the first checkpoint was written
        (tmp_path / "part" / name).unlink()
    (tmp_path / "part" / "best_policy.pt").write_bytes(b"stale")
    main(tiny(tmp_path, "part", episodes=3), factory())
    full, part = ((tmp_path / run / "episodes.csv").read_text() for run in ("full", "part"))
    assert part == full and part.count("episode,") == 1
    assert (tmp_path / "part" / "best_policy.pt").exists() == (tmp_path / "full" / "best_policy.pt").exists()
    if (tmp_path / "part" / "best_policy.pt").exists():
        assert (tmp_path / "part" / "best_policy.pt").read_bytes() != b"stale"


def test_resume_refuses_a_different_configuration(tmp_path):
    """Resuming with another learning rate is refused with the field named; a fresh run never overwrites."""
    main(tiny(tmp_path, episodes=1), factory())
    with pytest.raises(CheckpointError, match="learning_rate"):
        main(tiny(tmp_path, episodes=1, resume=True, learning_rate=0.5), factory())
    with pytest.raises(CheckpointError, match="selection"):  # the best policy's score would change meaning
        main(tiny(tmp_path, episodes=1, resume=True, selection="comfort-constrained"), factory())
    with pytest.raises(ValueError, match="--resume"):
        main(tiny(tmp_path, episodes=1), factory())


def test_tuning_options_train_and_resume(tmp_path):
    """per-action head + expected update + entropy + reward centring: trains, stores the offset, resumes exactly."""
    options = dict(critic_head="per-action", actor_update="expected", actor_entropy=0.05, reward_centering=True)
    whole = main(tiny(tmp_path, "whole", **options), factory())
    saved = load_checkpoint(tmp_path / "whole" / "checkpoint.pt")
    stored = load_checkpoint(tmp_path / "whole" / "buffer.pt")["buffer"]
    offset = saved["learner"]["reward_offset"]
    # the offset is the mean per-CAV reward of the rows collected before the first update
    first = tiny(tmp_path).learning_starts + 1
    rewards, mask = stored["reward"][:first], stored["mask"][:first]
    assert offset == pytest.approx(float(rewards[mask].mean()), rel=1e-6) and offset != 0.0
    main(tiny(tmp_path, "split", stop_after_episodes=2, **options), factory())
    main(tiny(tmp_path, "split", resume=True, **options), factory())
    again = load_checkpoint(tmp_path / "split" / "checkpoint.pt")
    assert again["learner"]["reward_offset"] == offset and whole["updates"] == again["learner"]["updates"]
    for key, value in saved["learner"]["actor"].items():
        assert torch.equal(value, again["learner"]["actor"][key]), key


def test_n_step_option_trains_and_resumes(tmp_path):
    """--n-step 4 with --time-feature on the slow-leader task: trains, and a killed run resumes exactly."""
    options = dict(n_step=4, time_feature=True)
    main(tiny(tmp_path, "whole", **options), factory())
    main(tiny(tmp_path, "split", stop_after_episodes=2, **options), factory())
    main(tiny(tmp_path, "split", resume=True, **options), factory())
    a = load_checkpoint(tmp_path / "whole" / "checkpoint.pt")["learner"]["critic"]
    b = load_checkpoint(tmp_path / "split" / "checkpoint.pt")["learner"]["critic"]
    assert all(torch.equal(value, b[key]) for key, value in a.items())
    with pytest.raises(ValueError, match="n_step"):
        Args(n_step=0, out="/dev/null")
