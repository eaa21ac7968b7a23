"""Model selection during training (cavshield.planner.selection): validation keeps the best policy, the
comfort-constrained rule, the score's ranking, the shielded reference."""

import dataclasses

import pytest
import torch

from cavshield.planner.checkpoint import load_checkpoint
from cavshield.planner.evaluate import EvalConfig, evaluate
from cavshield.planner.train_maddpg import Args, main
from tests.planner.fake_env import factory
from tests.planner.training_helpers import (
    tiny,
)


def test_validation_keeps_the_best_policy_which_evaluate_prefers(tmp_path):
    """eval_every=2: best_policy.pt holds the highest validation score logged; evaluate(DIR) uses it; a killed
    and resumed run keeps the same best policy as an uninterrupted one."""
    from cavshield.planner.selection import validate

    options = dict(episodes=6, eval_every=2, eval_episodes=4)
    summary = main(tiny(tmp_path, "whole", **options), factory())
    rows = [line.split(",") for line in (tmp_path / "whole" / "scalars.csv").read_text().splitlines()]
    scores = [float(value) for key, value, _ in rows if key == "eval/score"]
    assert len(scores) == 3 and summary["best_validation_score"] == max(scores)
    best = load_checkpoint(tmp_path / "whole" / "best_policy.pt")
    assert best["validation"]["score"] == max(scores) and best["episode"] == 2 * (1 + scores.index(max(scores)))
    # the stored actor reproduces its validation score
    from cavshield.planner.evaluate import load_policy

    policy, _ = load_policy(str(tmp_path / "whole" / "best_policy.pt"))
    again = validate(tiny(tmp_path, "whole", **options), policy.actor, factory())
    assert again["score"] == pytest.approx(max(scores))
    config = EvalConfig(episodes=4, steps=10, num_envs=4, seed=5)
    by_dir = evaluate(dataclasses.replace(config, policy=str(tmp_path / "whole")), factory())
    by_file = evaluate(dataclasses.replace(config, policy=str(tmp_path / "whole" / "best_policy.pt")), factory())
    assert (
        by_dir["policy"].startswith("best_policy.pt")
        and by_dir["average_velocity_mps"] == by_file["average_velocity_mps"]
    )
    main(tiny(tmp_path, "split", stop_after_episodes=3, **options), factory())
    main(tiny(tmp_path, "split", resume=True, **options), factory())
    split = load_checkpoint(tmp_path / "split" / "best_policy.pt")
    assert split["validation"]["score"] == best["validation"]["score"]
    for key, value in best["learner"]["actor"].items():
        assert torch.equal(value, split["learner"]["actor"][key]), key


def test_comfort_constrained_selection_keeps_the_fastest_policy_at_the_required_comfort(tmp_path):
    """selection='comfort-constrained': c_req is the reference policy's validation comfort plus δ (keep-lane
    on the fixture: every CAV keeps comfort 3, so c_req = 3 + δ), every logged score is the exact-penalty
    closed form v̄ - 1000·max(0, c_req - c̄) of the logged v̄ and c̄, and best_policy.pt holds the maximum."""
    options = dict(
        episodes=6,
        eval_every=2,
        eval_episodes=4,
        selection="comfort-constrained",
        selection_reference="keep-lane",
        selection_margin=-0.5,
    )
    summary = main(tiny(tmp_path, "run", **options), factory())
    rows = [line.split(",") for line in (tmp_path / "run" / "scalars.csv").read_text().splitlines()]
    logged = {
        key: [float(v) for k, v, _ in rows if k == key]
        for key in ("eval/average_velocity_mps", "eval/comfort", "eval/score", "eval/comfort_required")
    }
    assert len(logged["eval/score"]) == 3 and logged["eval/comfort_required"] == [2.5] * 3
    want = [v - 1000.0 * max(0.0, 2.5 - c) for v, c in zip(logged["eval/average_velocity_mps"], logged["eval/comfort"])]
    assert logged["eval/score"] == pytest.approx(want)
    assert summary["best_validation_score"] == max(want)
    best = load_checkpoint(tmp_path / "run" / "best_policy.pt")
    assert best["validation"]["score"] == pytest.approx(max(want))
    # validate() on its own computes the same bar, so the stored actor reproduces its score
    from cavshield.planner.evaluate import load_policy
    from cavshield.planner.selection import validate

    policy, _ = load_policy(str(tmp_path / "run" / "best_policy.pt"))
    assert validate(tiny(tmp_path, "run", **options), policy.actor, factory())["score"] == pytest.approx(max(want))


def test_selection_score_ranks_unsafe_policies_below_safe_ones():
    """The exact penalty: a policy short of c_req by 0.001 loses 1 m/s; one unsafe action executed loses
    1000 m/s, so any safe policy beats any unsafe one; the score selection is w·v̄ + c̄."""
    from cavshield.planner.selection import selection_score

    args = Args(out="/dev/null")
    assert selection_score(args, 22.40, 2.9840, 2.9835) == pytest.approx(22.40)
    assert selection_score(args, 22.45, 2.9825, 2.9835) == pytest.approx(22.45 - 1.0)
    assert selection_score(args, 30.0, 2.99, 2.98, unsafe=1) < selection_score(args, 20.0, 2.90, 2.98)
    assert selection_score(dataclasses.replace(args, selection="score"), 22.0, 2.98, None) == pytest.approx(
        0.1 * 22.0 + 2.98
    )
    with pytest.raises(ValueError, match="required comfort"):
        selection_score(args, 22.0, 2.98, None)


def test_the_selection_reference_runs_shielded_for_an_unshielded_learner(tmp_path):
    """MADDPG validates unshielded, but the comfort bar comes from the reference as evaluate runs it."""
    from cavshield.planner.selection import required_comfort

    seen = []
    make = factory()

    def spy(args, batch_size=None, seed=None, shielded=None):
        seen.append(shielded)
        return make(args, batch_size, seed, shielded)

    args = tiny(
        tmp_path,
        algo="maddpg",
        selection="comfort-constrained",
        selection_reference="keep-lane",
        selection_margin=0.25,
        eval_every=1,
        eval_episodes=4,
    )
    assert required_comfort(args, spy) == pytest.approx(3.25) and seen == [True]


@pytest.mark.parametrize(
    "field,value", [("selection", "best"), ("selection_reference", "mpc"), ("selection_margin", float("nan"))]
)
def test_selection_option_validation(field, value):
    with pytest.raises(ValueError, match=field):
        Args(**{field: value}, out="/dev/null")
