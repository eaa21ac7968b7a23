"""`cavshield evaluate --video`: the first episode, one frame per control step, ES / overrides marked."""

from __future__ import annotations

import pytest

from cavshield.planner.evaluate import EvalConfig, evaluate


def test_evaluate_writes_the_first_episode_as_video(tmp_path):
    """2 decisions of 10 control steps each give 20 frames; the env's callback is removed afterwards."""
    iio = pytest.importorskip("imageio.v3")
    out = tmp_path / "eval.gif"
    metrics = evaluate(EvalConfig(policy="keep-lane", episodes=2, num_envs=2, steps=2, video=str(out)))
    assert metrics["episodes"] == 2
    assert iio.imread(out, index=None).shape[0] == 20


def test_evaluate_video_into_a_missing_folder_fails_first(tmp_path):
    """A --video path in a missing folder is a ValueError naming the flag."""
    with pytest.raises(ValueError, match="--video: folder"):
        evaluate(EvalConfig(policy="keep-lane", episodes=1, num_envs=1, steps=1, video=str(tmp_path / "x" / "a.gif")))
