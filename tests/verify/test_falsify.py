"""The falsification campaign: adversarial closed-loop simulator episodes with the real shield."""

from __future__ import annotations

import numpy as np
import pytest

from cavshield.shield.params import ShieldParams
from cavshield.verify.config import UncertaintyBounds, VerifyConfig
from cavshield.verify.falsify import (
    PARAMETERS,
    UNIT_EPISODES,
    EpisodeSpec,
    ExtremeErrors,
    physical_parameters,
    population_size,
    replay_episode,
    run_falsify,
    run_unit,
)
from tests.verify.planted import planted_bugs

#: Short episodes (10 s) keep the tests fast; the campaign default is 20 s.
SHORT = EpisodeSpec(steps=100)


def test_parameters_map_the_unit_box_to_the_physical_ranges():
    """θ = 0 and θ = 1 give each parameter's range ends (times scaled by the episode length, 10 s)."""
    low = physical_parameters(np.zeros((1, len(PARAMETERS))), SHORT, 0.1)
    high = physical_parameters(np.ones((1, len(PARAMETERS))), SHORT, 0.1)
    assert low["brake_duration"][0] == 0.2 and high["brake_duration"][0] == 7.0
    assert high["brake_start"][0] == pytest.approx(10.0)  # fraction 1 of 100 steps x 0.1 s
    assert high["cut_in_time"][0] == pytest.approx(12.5)  # 1.25 x 10 s: beyond the episode, no cut-in
    assert low["cycles"][0] == 1 and high["cycles"][0] == 6


def test_extreme_errors_sit_on_the_bounds():
    """The adversarial measurement generator returns only the interval's ends."""
    values = ExtremeErrors(0).uniform(-0.5, 0.5, (1000,))
    assert set(np.unique(values)) == {-0.5, 0.5}


def test_population_is_a_multiple_of_the_unit():
    """Generations are whole units of episodes (fixed units -> identical results for any --workers)."""
    for n in (8, 48, 384, 5000):
        assert population_size(n) % UNIT_EPISODES == 0 and 8 <= population_size(n) <= 64


def test_sound_default_finds_no_violation():
    """The default shield with perception and age bounds: no CAV-caused headway <= D_s, no unsafe action."""
    config = VerifyConfig(bounds=UncertaintyBounds(0.5, 0.3, 0.1))
    result = run_falsify(config, 16, progress=False, spec=SHORT)
    assert result.violations == 0, result.details.get("counterexample_summary")
    assert result.margin > 0
    assert result.details["unsafe_actions"] == 0 and result.details["cav_at_fault_collisions"] == 0


@planted_bugs
def test_planted_bug_is_found_and_replays(params):
    """A planted bug gives a CAV-caused headway <= D_s, and the saved episode reproduces it."""
    config = VerifyConfig(shield=params)
    result = run_falsify(config, 32, progress=False, spec=SHORT)
    assert result.violations > 0 and result.margin <= 0
    assert replay_episode(config, result.counterexample["case"]) is True


def test_units_are_deterministic():
    """The same θ and seed give the same episodes (the basis of --workers independence and --replay)."""
    theta = np.random.default_rng(3).random((2, len(PARAMETERS)))
    spec = EpisodeSpec(steps=30)
    assert run_unit(VerifyConfig(), spec, theta, 11) == run_unit(VerifyConfig(), spec, theta, 11)


def test_results_identical_for_any_worker_count():
    """--workers 2 gives exactly the result of --workers 1."""
    spec = EpisodeSpec(steps=30)
    config = VerifyConfig(shield=ShieldParams(response_time=0.0, allow_unsound=True))
    one = run_falsify(config, 16, workers=1, progress=False, spec=spec)
    two = run_falsify(config, 16, workers=2, progress=False, spec=spec)
    assert (one.cases, one.violations, one.margin) == (two.cases, two.violations, two.margin)
    assert one.counterexample == two.counterexample


@pytest.mark.parametrize("scenario", ["lane-drop", "trucks", "obstacle-corner"])
def test_falsification_runs_on_every_scenario(scenario, tmp_path, capsys):
    """``cavshield verify --falsify N --scenario S`` runs the adversarial episodes on the other scenarios (their
    obstacles, closures and trucks included) and the shield passes; an unknown scenario is a clear error."""
    import json

    from cavshield.cli import main

    report = tmp_path / "report.json"
    argv = ["verify", "--falsify", "4", "--scenario", scenario, "--no-progress", "--workers", "1"]
    assert main(argv + ["--json", str(report)]) == 0
    part = json.loads(report.read_text())["parts"][0]
    assert part["part"] == "falsify" and part["cases"] == 4 and part["violations"] == 0
    assert main(["verify", "--falsify", "2", "--scenario", "nowhere", "--no-progress"]) == 2
    assert "unknown scenario 'nowhere'" in capsys.readouterr().err
